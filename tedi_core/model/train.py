"""Training TEDi: per-frame noise levels, the three losses, EMA weights, checkpoints, resume.

One step (Sec. 3.2): take clean windows x0 (B, C, K); give every frame its own level, drawn per
sample either i.i.d. uniform in [0, T) (probability p, the paper's random schedule) or as one of
the inference staircases (s-frame steps for each trained frames-per-step s); noise them with
q_sample; the network predicts x0; minimise the weighted losses.

A conditioned model (config `conditioned = true`) also gets each frame's action and style ids
(tedi_core/data/labels.py): a window's clip labels, or for a chained window A's labels on A's
frames and B's on B's, so the network learns transitions between labelled actions; with probability
`relabel` a chained window carries B's labels on all its frames, so it also learns to leave a
buffer that disagrees with its labels (a stream that drifted into another gait). Label dropout
sets, each with probability `label_dropout`, both labels, the action alone or the style alone of a
sample to "no label", which trains the unconditioned path that classifier-free guidance needs. A
mirrored sample's labels are mirrored too ("wave-left-hand" <-> "wave-right-hand").

`init` warm-starts from a trained model.pt of the same network (its weights, EMA and
normaliser; label tables new to the network start at zero, so step 0 samples like it).

Run folder (`out`): `train.csv` (log), `loss.png` (curves), `last.pt` (full state for
--resume), `model.pt` (the EMA model alone, what sampling loads).
"""

from __future__ import annotations

import csv
import hashlib
import logging
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from torch.utils.data import (
    DataLoader,
    Dataset,
    DistributedSampler,
    RandomSampler,
    Sampler,
    WeightedRandomSampler,
)
from tqdm import tqdm

from tedi_core.data.augment import Mirror, augment_batch, turn
from tedi_core.data.chaining import ClipChainer, smoothed_speed, trim_still_ends
from tedi_core.data.dataset import Corpus, WindowDataset
from tedi_core.data.features import FeatureLayout
from tedi_core.data.labels import NULL
from tedi_core.data.normalizer import Normalizer
from tedi_core.data.rotations import sixd_to_matrix
from tedi_core.model.advice import SamplingAdvice
from tedi_core.model.checkpoint import model_payload, read_checkpoint, save_checkpoint
from tedi_core.model.config import ModelConfig, TrainConfig
from tedi_core.model.denoiser import Denoiser
from tedi_core.model.distributed import DistInfo
from tedi_core.model.gaits import gaits_of_corpus
from tedi_core.model.losses import LossTerms, TediLoss
from tedi_core.model.rootframe import heading_frame
from tedi_core.model.schedule import NoiseSchedule, staircase
from tedi_core.model.unet import Unet1D

log = logging.getLogger(__name__)

ROTATION_MIN_STD = 0.05  # std floor of 6D rotation (and contact) channels, which lie in [-1, 1]

CSV_FIELDS = (
    "step",
    "seconds",
    "lr",
    "loss",
    "recon",
    "fk",
    "foot",
    "val_loss",
    "val_recon",
    "val_fk",
    "val_foot",
    "it_per_s",
    "vel",  # after it_per_s: older run folders keep their columns when resumed
    "val_vel",
    "speed",
    "val_speed",
    "turn",
    "val_turn",
)


def sample_training_levels(
    batch: int, config: ModelConfig, p_random: float, shared: bool, generator: torch.Generator
) -> Tensor:
    """(B, K) levels: per sample i.i.d. random with probability p_random, else a staircase.

    With `shared` (the authors' curriculum) the random samples use one level for all frames.
    """
    k = config.window
    if shared:
        random = torch.randint(0, k, (batch, 1), generator=generator).expand(batch, k)
    else:
        random = torch.randint(0, k, (batch, k), generator=generator)
    stairs = torch.stack([staircase(k, s) for s in config.frames_per_step])  # (S, K)
    pick = torch.randint(0, len(config.frames_per_step), (batch,), generator=generator)
    use_random = torch.rand(batch, generator=generator) < p_random
    return torch.where(use_random[:, None], random, stairs[pick])


class Ema:
    """Exponential moving average of a network's weights (float32 copies)."""

    def __init__(self, network: nn.Module, decay: float) -> None:
        self.decay = decay
        self.weights = {k: v.detach().clone().float() for k, v in network.state_dict().items()}

    @torch.no_grad()
    def update(self, network: nn.Module, step: int) -> None:
        decay = min(self.decay, (1 + step) / (10 + step))  # short memory early on
        for k, v in network.state_dict().items():
            if v.dtype.is_floating_point:
                self.weights[k].lerp_(v.float(), 1 - decay)
            else:
                self.weights[k].copy_(v)


@dataclass(frozen=True)
class RunFiles:
    out: Path

    @property
    def csv(self) -> Path:
        return self.out / "train.csv"

    @property
    def plot(self) -> Path:
        return self.out / "loss.png"

    @property
    def last(self) -> Path:
        return self.out / "last.pt"

    @property
    def model(self) -> Path:
        return self.out / "model.pt"


class Trainer:
    def __init__(
        self,
        corpus: Corpus,
        model_cfg: ModelConfig,
        train_cfg: TrainConfig,
        out: Path,
        dist: DistInfo,
        device: torch.device,
        progress: bool = True,
    ) -> None:
        self.corpus, self.model_cfg, self.cfg = corpus, model_cfg, train_cfg
        self.files, self.dist, self.device, self.progress = RunFiles(out), dist, device, progress
        train_ids, val_ids = corpus.split(train_cfg.val_fraction)
        k = model_cfg.window
        clips = [corpus.features[i] for i in train_ids]
        need_speed = train_cfg.trim_still or train_cfg.still_weight < 1
        speeds = (
            [smoothed_speed(c, corpus.skeleton, corpus.fps) for c in clips] if need_speed else []
        )
        if train_cfg.trim_still:
            cut = [
                trim_still_ends(c, v, train_cfg.still_speed, train_cfg.trim_keep)
                for c, v in zip(clips, speeds, strict=True)
            ]
            speeds = [
                trim_still_ends(v[:, None], v, train_cfg.still_speed, train_cfg.trim_keep)[:, 0]
                for v in speeds
            ]
            clips = cut
        vocab = model_cfg.vocabulary
        self.conditioned = bool(vocab)
        labels = [vocab.clip_ids(corpus.clips[i].labels) for i in train_ids]  # (2,) per clip
        self.clip_labels = labels  # of `clips`, what the chainer draws from
        self.train_clips = [c for c in clips if c.shape[0] >= k]
        self.train_labels = [lab for c, lab in zip(clips, labels, strict=True) if c.shape[0] >= k]
        self.train_speeds = [v for c, v in zip(clips, speeds, strict=False) if c.shape[0] >= k]
        val_ids = [i for i in val_ids if corpus.features[i].shape[0] >= k]
        self.val_clips = [corpus.features[i] for i in val_ids]
        self.val_labels = [vocab.clip_ids(corpus.clips[i].labels) for i in val_ids]
        if not self.train_clips:
            raise ValueError(f"no training clip is at least {k} frames long")
        self.chainer = (  # every training clip, short ones too, can lend a tail or a head
            ClipChainer(clips, corpus.skeleton, k, train_cfg.chain_blend)
            if train_cfg.chain > 0
            else None
        )
        skel = corpus.skeleton
        self.layout = FeatureLayout.for_skeleton(skel)
        self.mirror = Mirror.for_skeleton(skel, _sample_rotations(self.train_clips, self.layout))
        self.top_joints = [j for j, p in enumerate(skel.parents) if p < 0]
        init = read_checkpoint(train_cfg.init) if train_cfg.init else None
        # a warm start keeps the sampling advice of the model it starts from
        self.advice = (
            SamplingAdvice.from_dict(init["metadata"].get("sampling", {})) if init else None
        )
        self.normalizer = (
            Normalizer.from_dict(init["normalizer"]) if init else self._fit_normalizer()
        )
        self.schedule = NoiseSchedule(k).to(device)
        self.loss = TediLoss(
            skel,
            self.normalizer.to(device),
            model_cfg.fps,
            train_cfg.loss,
            train_cfg.w_recon,
            train_cfg.w_fk,
            train_cfg.w_foot,
            train_cfg.w_vel,
            train_cfg.w_speed,
            train_cfg.w_turn,
        )
        torch.manual_seed(train_cfg.seed)
        self.network = Unet1D(model_cfg.unet).to(device)
        if init is not None:
            self._warm_start(init)
        self.ema = Ema(self.network, train_cfg.ema_decay)
        self.target = model_cfg.target
        tables = [p for n, p in self.network.named_parameters() if n.startswith("label_embeds.")]
        rest = [p for n, p in self.network.named_parameters() if not n.startswith("label_embeds.")]
        groups = [{"params": rest, "lr_scale": 1.0}]
        if tables:  # label tables learn at label_lr_scale times the rate, without weight decay
            groups.append(
                {"params": tables, "lr_scale": train_cfg.label_lr_scale, "weight_decay": 0}
            )
        self.optimizer = torch.optim.AdamW(
            groups, lr=train_cfg.lr, weight_decay=train_cfg.weight_decay
        )
        self.step = 0
        self.generator = torch.Generator().manual_seed(train_cfg.seed * 1000 + dist.rank)
        self.fingerprint = data_fingerprint(corpus, train_cfg.val_fraction)

    def _denoiser(self, network: nn.Module) -> Denoiser:
        heading = heading_frame(
            self.model_cfg.root_frame, self.corpus.skeleton, self.layout, self.normalizer
        )
        return Denoiser(
            network, self.schedule, self.target, self.model_cfg.skip_power, heading=heading
        )

    def _clean(self, levels: Tensor) -> Tensor:
        """(B, K) levels -> how clean each frame's input is, 1 - level / T (the turn loss)."""
        return 1.0 - levels.float() / self.model_cfg.unet.num_levels

    def _warm_start(self, init: dict[str, Any]) -> None:
        """Weights of a trained model of the same network; only label tables may be new."""
        weights = {k: v.float() for k, v in init["weights"].items()}
        result = self.network.load_state_dict(weights, strict=False)
        missing = [k for k in result.missing_keys if not k.startswith("label_embeds.")]
        if missing or result.unexpected_keys:
            raise ValueError(
                f"{self.cfg.init}: not the same network (missing {missing[:3]}, "
                f"unexpected {result.unexpected_keys[:3]})"
            )
        log.info("warm start from %s (step %s)", self.cfg.init, init.get("step"))

    def _fit_normalizer(self) -> Normalizer:
        """Statistics of the data as the network sees it: mirrored and turned copies included.

        Floors keep nearly constant channels from being blown up: rotation and contact
        channels live in [-1, 1], root channels are lengths (floored at 0.1% of the body).
        """
        clips = list(self.train_clips)
        gen = torch.Generator().manual_seed(self.cfg.seed)
        if self.cfg.mirror:
            clips += [self.mirror(c) for c in self.train_clips]
        if self.cfg.turn:
            clips = [
                turn(
                    c,
                    torch.rand((), generator=gen, dtype=torch.float64) * 2 * torch.pi,
                    self.top_joints,
                )
                for c in clips
            ]
        floor = torch.full((self.layout.channels,), ROTATION_MIN_STD)
        floor[self.layout.root] = 1e-3 * self.corpus.skeleton.size()
        floor[self.layout.contacts] = ROTATION_MIN_STD
        return Normalizer.fit(clips, floor)

    # -- the loop ---------------------------------------------------------------------------
    def run(self, resume: bool = False) -> None:
        if resume and self.files.last.exists():
            self._load_state()
            self._trim_log()
        self.files.out.mkdir(parents=True, exist_ok=True)
        trained = self.dist.wrap(self.network)
        batches = self._batches()
        bar = tqdm(
            total=self.cfg.steps,
            initial=self.step,
            desc="training",
            unit="it",
            disable=not (self.progress and self.dist.is_main),
            dynamic_ncols=True,
        )
        last_save = time.monotonic()
        window_start, window_steps = time.monotonic(), 0
        terms = None
        while self.step < self.cfg.steps:
            terms = self._train_step(trained, next(batches))
            self.step += 1
            window_steps += 1
            bar.update(1)
            bar.set_postfix(loss=f"{float(terms.total):.4f}", refresh=False)
            row: dict[str, Any] | None = None
            if self.step % self.cfg.log_every == 0 or self.step == self.cfg.steps:
                now = time.monotonic()
                row = {
                    **terms.as_floats(),
                    "it_per_s": window_steps / max(now - window_start, 1e-9),
                }
                window_start, window_steps = now, 0
            if self.step % self.cfg.val_every == 0 or self.step == self.cfg.steps:
                row = {**(row or terms.as_floats()), **self.validate()}
            if row is not None and self.dist.is_main:
                self._log(row)
            if time.monotonic() - last_save > 60 * self.cfg.checkpoint_minutes:
                self.save()
                last_save = time.monotonic()
        bar.close()
        self.save()
        self.dist.check_replicas(self.network, self.files.out)

    def _train_step(self, trained: nn.Module, batch: tuple[Tensor, Tensor | None]) -> LossTerms:
        x0, labels = batch
        cfg = self.cfg
        lr = cfg.lr * lr_factor(self.step, cfg)
        for group in self.optimizer.param_groups:
            group["lr"] = lr * group.get("lr_scale", 1.0)
        shared = self.step < cfg.curriculum_steps
        levels = sample_training_levels(
            x0.shape[0], self.model_cfg, cfg.p_random, shared, self.generator
        ).to(self.device)
        noise = torch.randn(x0.shape, generator=self.generator).to(self.device)
        x_t = self.schedule.q_sample(x0, levels, noise)
        denoiser = self._denoiser(trained)
        if labels is not None:
            labels = self._drop_labels(labels).to(self.device)
        terms = self.loss(denoiser(x_t, levels, labels=labels), x0, self._clean(levels))
        self.optimizer.zero_grad(set_to_none=True)
        terms.total.backward()
        torch.nn.utils.clip_grad_norm_(self.network.parameters(), cfg.grad_clip)
        self.optimizer.step()
        self.ema.update(self.network, self.step)
        return terms.detach()

    def _drop_labels(self, labels: Tensor) -> Tensor:
        """(B, 2, K) labels with label dropout: per sample, with probability p each, no labels,
        no action, or no style."""
        p = self.cfg.label_dropout
        u = torch.rand(labels.shape[0], generator=self.generator)
        drop_action = u < 2 * p  # [0, p): both, [p, 2p): the action
        drop_style = (u < p) | ((u >= 2 * p) & (u < 3 * p))
        keep = torch.stack([~drop_action, ~drop_style], dim=1)[:, :, None]  # (B, 2, 1)
        return torch.where(keep, labels, torch.full_like(labels, NULL))

    def _window_weights(self, index: list[tuple[int, int]]) -> Tensor:
        """(N,) float64 draw weights of the windows (clip, start): still windows weigh
        still_weight, and with `balance` every window 1 / (its action's windows) ** balance."""
        cfg, k = self.cfg, self.model_cfg.window
        weights = torch.ones(len(index), dtype=torch.float64)
        if cfg.still_weight < 1:
            mean = [float(self.train_speeds[c][s : s + k].mean()) for c, s in index]
            weights[torch.tensor(mean) < cfg.still_speed] = cfg.still_weight
        if cfg.balance:
            action = torch.tensor([int(self.train_labels[c][0]) for c, _ in index])
            counts = torch.bincount(action).double()
            weights = weights / counts[action] ** cfg.balance
        return weights

    def _batches(self) -> Iterator[tuple[Tensor, Tensor | None]]:
        """Endless augmented, normalised training batches (B, C, K) on the device, with their
        labels (B, 2, K) (None for an unconditioned model)."""
        windows = WindowDataset(self.train_clips, self.model_cfg.window, self.cfg.stride, None)
        data = _Labelled(windows, self.train_labels)
        sampler: Sampler[int]
        if self.cfg.still_weight < 1 or self.cfg.balance:  # i.i.d. draws per process
            weights = self._window_weights(windows.index)
            gen = torch.Generator().manual_seed(self.cfg.seed * 1000 + self.dist.rank)
            sampler = WeightedRandomSampler(
                weights.tolist(), len(data), replacement=True, generator=gen
            )
        elif self.dist.world > 1:
            sampler = DistributedSampler(data, self.dist.world, self.dist.rank, seed=self.cfg.seed)
        else:
            sampler = RandomSampler(data, generator=torch.Generator().manual_seed(self.cfg.seed))
        loader = DataLoader(
            data, self.cfg.batch_size, sampler=sampler, drop_last=True, num_workers=self.cfg.workers
        )
        epoch = self.step * self.cfg.batch_size // max(1, len(data))
        while True:
            if isinstance(sampler, DistributedSampler):
                sampler.set_epoch(epoch)
            for raw, clip_ids in loader:  # (B, C, K) raw features, (B, 2) their clips' labels
                k = raw.shape[-1]
                labels = clip_ids[:, :, None].expand(-1, -1, k).clone()  # (B, 2, K)
                chained, labels = self._chain(raw.transpose(1, 2), labels)
                flip = torch.rand(raw.shape[0], generator=self.generator) < 0.5
                x = augment_batch(
                    chained,
                    self.mirror if self.cfg.mirror else None,
                    self.top_joints,
                    self.cfg.turn,
                    self.generator,
                    flip=flip,
                )
                if self.cfg.mirror:
                    labels = torch.where(
                        flip[:, None, None], self.model_cfg.vocabulary.mirror(labels), labels
                    )
                x = self.normalizer.normalize(x).transpose(1, 2).contiguous().to(self.device)
                yield x, (labels if self.conditioned else None)
            epoch += 1

    def _chain(self, windows: Tensor, labels: Tensor) -> tuple[Tensor, Tensor]:
        """(B, K, C) and (B, 2, K): each window replaced by a chained one with probability
        `chain`, its labels by its two clips' labels, each on its own frames (B's on all of them
        with probability `relabel`)."""
        if self.chainer is None:
            return windows, labels
        picks = (torch.rand(windows.shape[0], generator=self.generator) < self.cfg.chain).tolist()
        if not any(picks):
            return windows, labels
        relabel = [False] * windows.shape[0]  # no draw when off: older runs replay unchanged
        if self.cfg.relabel > 0:
            relabel = (
                torch.rand(len(relabel), generator=self.generator) < self.cfg.relabel
            ).tolist()
        out, out_labels = windows.clone(), labels.clone()
        for i, pick in enumerate(picks):
            if pick:
                window, first, second, a = self.chainer.draw(self.generator)
                out[i] = window.to(out)
                out_labels[i] = chained_labels(
                    self.clip_labels[first],
                    self.clip_labels[second],
                    a,
                    window.shape[0],
                    relabel[i],
                )
        return out, out_labels

    # -- validation -------------------------------------------------------------------------
    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """Loss of the EMA network on held-out files, with fixed windows, levels and noise."""
        if not self.val_clips:
            return {}
        data = _Labelled(
            WindowDataset(self.val_clips, self.model_cfg.window, self.cfg.stride, self.normalizer),
            self.val_labels,
        )
        count = min(len(data), self.cfg.val_batches * self.cfg.batch_size)
        picks = torch.linspace(0, len(data) - 1, count).long().tolist()
        network = Unet1D(self.model_cfg.unet).to(self.device)
        network.load_state_dict(self.ema.weights)
        network.eval()
        gen = torch.Generator().manual_seed(12345)
        totals: dict[str, float] = {}
        chunks = [picks[i : i + self.cfg.batch_size] for i in range(0, count, self.cfg.batch_size)]
        for chunk in chunks:
            items = [data[i] for i in chunk]
            x0 = torch.stack([x for x, _ in items]).to(self.device)
            frames = x0.shape[-1]
            labels = (
                torch.stack([ids for _, ids in items])[:, :, None]
                .expand(-1, -1, frames)
                .to(self.device)
                if self.conditioned
                else None
            )
            levels = sample_training_levels(
                len(chunk), self.model_cfg, self.cfg.p_random, False, gen
            ).to(self.device)
            noise = torch.randn(x0.shape, generator=gen).to(self.device)
            x_t = self.schedule.q_sample(x0, levels, noise)
            terms = self.loss(
                self._denoiser(network)(x_t, levels, labels=labels), x0, self._clean(levels)
            )
            for k, v in terms.as_floats().items():
                totals[k] = totals.get(k, 0.0) + v * len(chunk) / count
        return {("val_loss" if k == "total" else f"val_{k}"): v for k, v in totals.items()}

    # -- files ------------------------------------------------------------------------------
    def _log(self, row: dict[str, Any]) -> None:
        new = not self.files.csv.exists()
        with self.files.csv.open("a", newline="") as fh:
            writer = csv.DictWriter(fh, CSV_FIELDS)
            if new:
                writer.writeheader()
            seconds = time.time()
            lr = self.cfg.lr * lr_factor(self.step - 1, self.cfg)
            total = row.pop("total", None)
            writer.writerow(
                {
                    "step": self.step,
                    "seconds": f"{seconds:.1f}",
                    "lr": f"{lr:.3g}",
                    "loss": total,
                    **{k: row[k] for k in row if k in CSV_FIELDS},
                }
            )

    def _trim_log(self) -> None:
        """Drop the log rows after the resumed step: a run stopped after its last checkpoint
        logged steps that are now trained again."""
        if not (self.dist.is_main and self.files.csv.exists()):
            return
        with self.files.csv.open(newline="") as fh:
            reader = csv.DictReader(fh)
            fields, rows = reader.fieldnames, list(reader)
        kept = [r for r in rows if int(r["step"]) <= self.step]
        if len(kept) == len(rows) or fields is None:
            return
        with self.files.csv.open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fields)
            writer.writeheader()
            writer.writerows(kept)

    def save(self) -> None:
        if not self.dist.is_main:
            return
        meta = {
            "data_fingerprint": self.fingerprint,
            "train_config": self.cfg.to_dict(),
            "data_root": self.corpus.root,
            "clips": len(self.corpus.clips),
        }
        if self.model_cfg.vocabulary:
            gaits = gaits_of_corpus(self.corpus, self.model_cfg.vocabulary.actions)
            if gaits is not None:
                meta["gaits"] = gaits.to_dict()
        payload = model_payload(
            self.model_cfg,
            self.corpus.skeleton,
            self.normalizer,
            self.ema.weights,
            self.step,
            meta,
            self.advice,
        )
        save_checkpoint(self.files.model, payload)
        state = {
            **payload,
            "raw_weights": {k: v.detach().cpu() for k, v in self.network.state_dict().items()},
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "torch_rng": torch.get_rng_state(),
        }
        save_checkpoint(self.files.last, state)
        plot_losses(self.files.csv, self.files.plot)

    def _load_state(self) -> None:
        state = read_checkpoint(self.files.last)
        if state["metadata"].get("data_fingerprint") != self.fingerprint:
            log.warning("resuming on different data than %s was trained on", self.files.last)
        self.network.load_state_dict(state["raw_weights"])
        self.ema.weights = {k: v.clone() for k, v in state["weights"].items()}
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        self.step = int(state["step"])
        log.info("resumed from %s at step %d", self.files.last, self.step)


def chained_labels(first: Tensor, second: Tensor, a: int, k: int, relabelled: bool) -> Tensor:
    """(2, K) labels of a chained window whose first `a` frames come from a clip labelled `first`
    (2,) and the rest from one labelled `second`: each clip's labels on its own frames, or
    `second` on every frame when `relabelled`. A relabelled window is what a stream looks like
    when it has drifted from its labels (the clean frames show A, every label asks for B): the
    network learns that the frames to come follow the labels, not the buffer."""
    out = second[:, None].expand(-1, k).clone()
    if not relabelled:
        out[:, :a] = first[:, None]
    return out


class _Labelled(Dataset[tuple[Tensor, Tensor]]):
    """A WindowDataset's windows with their clip's label ids (2,)."""

    def __init__(self, windows: WindowDataset, clip_labels: list[Tensor]) -> None:
        self.windows = windows
        self.clip_labels = clip_labels

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, i: int) -> tuple[Tensor, Tensor]:
        return self.windows[i], self.clip_labels[self.windows.index[i][0]]


def lr_factor(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up to 1, then cosine decay to lr_min_ratio at cfg.steps."""
    if step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    progress = min(1.0, (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps))
    return cfg.lr_min_ratio + (1 - cfg.lr_min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


def data_fingerprint(corpus: Corpus, val_fraction: float) -> str:
    h = hashlib.sha256(f"{corpus.fps}|{val_fraction}".encode())
    for clip, feats in zip(corpus.clips, corpus.features, strict=True):
        h.update(f"{clip.path}|{tuple(feats.shape)}|{float(feats.double().sum()):.6e}\n".encode())
    return h.hexdigest()[:16]


def _sample_rotations(clips: list[Tensor], layout: FeatureLayout, limit: int = 20_000) -> Tensor:
    """(N, J, 3, 3) local rotations from up to `limit` frames, to settle mirror frames."""
    frames = torch.cat(clips)[:: max(1, sum(c.shape[0] for c in clips) // limit)]
    return sixd_to_matrix(
        frames[:, layout.rotations].double().unflatten(-1, (layout.num_joints, 6))
    )


def plot_losses(csv_path: Path, png_path: Path) -> None:
    """Training and validation loss curves (log scale) from the CSV log."""
    if not csv_path.exists():
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with csv_path.open() as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    terms = ("recon", "fk", "foot", "speed", "turn")  # one never trained (0 throughout): left out
    for ax, keys in zip(axes, (("loss", "val_loss"), terms), strict=True):
        for key in keys:
            pts = [(int(r["step"]), float(r[key])) for r in rows if r.get(key) and float(r[key])]
            if pts:
                ax.plot(*zip(*pts, strict=True), label=key, marker="." if "val" in key else None)
        ax.set_yscale("log")
        ax.set_xlabel("step")
        ax.legend()
        ax.grid(alpha=0.3)
    axes[0].set_title("total loss (train, validation with EMA weights)")
    axes[1].set_title("training loss terms")
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)
