"""A small action and style classifier of motion windows, trained on real data, to score motion.

Input, per frame (`frame_inputs`), independent of where the character stands or faces: the body
joints' positions relative to the root's ground point, in skeleton sizes, in the body's facing
frame (x lateral, y up, z forward; facing from the hip joints as bodyparts.facing has it), then
the root's ground velocity in that frame (sizes/s, 2) and its turning rate (rad/s, 1). Mirroring
left/right is exact on these inputs: lateral coordinates, lateral velocity and turning change
sign and left and right joints swap (`mirror_inputs`).

A window is W consecutive frames (default 60, 2 s at 30 fps) and is attributed to its END
frame s + W - 1: the classifier has seen only frames up to the frame it speaks for. The network
(two strided 1D convs, mean and max pooling over time, two linear heads) outputs one action and
one style distribution per window. Ids are the generative model's (labels.Vocabulary built from
the training clips' labels, id 0 the null label), so a requested id is compared directly.

Training (`train_classifier`): random windows of the training files with mirror augmentation
(labels mirrored too), the step with the best mean of action and style top-1 accuracy on
validation-file windows kept (Corpus.split, the generative model's split). Clips shorter than a
window are left out. `cached_classifier` trains once per data and settings and caches the
checkpoint under $TEDI_CACHE_DIR.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from tqdm import tqdm

from tedi_core.data.dataset import Corpus, default_cache_dir, load_corpus
from tedi_core.data.features import decode_motion
from tedi_core.data.labels import NULL, Vocabulary
from tedi_core.data.motion import Motion
from tedi_core.data.skeleton import Skeleton, SkeletonError
from tedi_core.model.checkpoint import CheckpointError, read_checkpoint, save_checkpoint

log = logging.getLogger(__name__)

KIND = "motion-classifier/1"  # the checkpoint's kind, beside checkpoint.FORMAT
# the actions that tell how the character travels; the CLI reports them one by one
LOCOMOTION: tuple[str, ...] = ("walk", "run", "dash", "walk-back", "walk-left", "walk-right")
LOCOMOTION += ("walk-turn-left", "walk-turn-right")


@dataclass(frozen=True)
class ClassifierConfig:
    window: int = 60  # frames per window (2 s at 30 fps)
    hop: int = 10  # frames between the validation windows, and classify's default
    width: int = 64  # conv channels
    dropout: float = 0.2  # before the heads
    steps: int = 3000  # training steps at most
    batch: int = 64  # windows per step
    lr: float = 2e-3  # AdamW, cosine decay to 0
    eval_every: int = 200  # steps between validation checks; the best check is kept
    val_fraction: float = 0.1  # the corpus split (the generative model's)
    seed: int = 0


@dataclass(frozen=True)
class Prediction:
    """Per window, probabilities over ids (column 0, the null label, is always 0) and argmax."""

    action_probs: Tensor  # (B, A + 1)
    style_probs: Tensor  # (B, S + 1)
    action: Tensor  # (B,) long ids
    style: Tensor  # (B,) long ids


@dataclass(frozen=True)
class Classification:
    """The windows of one motion: where each starts and what the classifier says of it."""

    starts: Tensor  # (W,) long: first frame; the window speaks for frame start + window - 1
    window: int
    prediction: Prediction

    @property
    def ends(self) -> Tensor:
        return self.starts + self.window - 1

    def frames_until(
        self, action: int, switch_frame: int, hold: int = 1, until: int | None = None
    ) -> int | None:
        """See `frames_until_agreement`; `action` is an id."""
        ends = self.ends
        agree = (self.prediction.action == action).tolist()
        for i, end in enumerate(ends.tolist()):
            if end < switch_frame:
                continue
            if until is not None and end >= until:
                return None
            if len(agree[i : i + hold]) == hold and all(agree[i : i + hold]):
                return int(end - switch_frame)
        return None


class ClassifierNet(nn.Module):
    """(B, D, W) normalised frame inputs -> action (B, A) and style (B, S) logits."""

    def __init__(self, inputs: int, width: int, actions: int, styles: int, dropout: float):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv1d(inputs, width, 5, padding=2),
            nn.GELU(),
            nn.Conv1d(width, width, 5, stride=2, padding=2),
            nn.GELU(),
            nn.Conv1d(width, width, 5, stride=2, padding=2),
            nn.GELU(),
        )
        self.drop = nn.Dropout(dropout)
        self.action = nn.Linear(2 * width, actions)
        self.style = nn.Linear(2 * width, styles)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        h = self.body(x)  # (B, width, W / 4)
        pooled = self.drop(torch.cat([h.mean(dim=-1), h.amax(dim=-1)], dim=-1))  # (B, 2 width)
        return self.action(pooled), self.style(pooled)


@dataclass(frozen=True, eq=False)
class MotionClassifier:
    """A trained classifier and what it needs to read motion: its skeleton, fps and input
    normalisation; `report` holds its figures on the validation files' windows."""

    config: ClassifierConfig
    vocabulary: Vocabulary
    skeleton: Skeleton
    fps: float
    mean: Tensor  # (D,) of the training frames' inputs
    std: Tensor  # (D,)
    network: ClassifierNet
    report: dict[str, Any] = field(default_factory=dict)  # validation figures (`evaluate`)

    def predict(self, windows: Tensor) -> Prediction:
        """windows: (B, W, D) frame inputs (`frame_inputs`), W = config.window."""
        self.network.eval()
        x = ((windows.float() - self.mean) / self.std).transpose(1, 2)  # (B, D, W)
        sizes = (len(self.vocabulary.actions), len(self.vocabulary.styles))
        with torch.no_grad():
            outs = [self.network(b) for b in x.split(1024)] if len(x) else []
        probs = []
        for k, n in enumerate(sizes):
            logits = torch.cat([o[k] for o in outs]) if outs else torch.zeros(0, n)
            p = torch.softmax(logits, dim=-1)
            probs.append(torch.cat([torch.zeros(len(p), 1), p], dim=-1))  # column 0: null
        return Prediction(probs[0], probs[1], probs[0].argmax(-1), probs[1].argmax(-1))

    def inputs(self, motion: Motion | Tensor) -> Tensor:
        """(N, D) frame inputs of a Motion of this skeleton, or of (N, C) features at self.fps."""
        if isinstance(motion, Tensor):
            motion = decode_motion(motion.double(), self.skeleton, self.fps)
        skel = motion.skeleton
        if skel.names != self.skeleton.names or skel.root != self.skeleton.root:
            raise SkeletonError("the motion's skeleton (joints, root) is not the classifier's")
        return frame_inputs(motion.resample(self.fps)).float()

    def classify(self, motion: Motion | Tensor, hop: int | None = None) -> Classification:
        """Every whole window of `motion`, `hop` frames apart (default config.hop); a motion
        shorter than a window has none. Features decode from any origin: inputs ignore it."""
        w, step = self.config.window, self.config.hop if hop is None else hop
        if step < 1:
            raise ValueError(f"hop must be at least 1 frame, got {step}")
        frames = self.inputs(motion)
        starts = torch.arange(0, max(0, len(frames) - w + 1), step)
        windows = frames.unfold(0, w, step).transpose(1, 2) if len(starts) else frames[:0, None]
        return Classification(starts, w, self.predict(windows[: len(starts)]))

    def save(self, path: str | os.PathLike[str]) -> None:
        save_checkpoint(
            path,
            {
                "kind": KIND,
                "config": asdict(self.config),
                "vocabulary": self.vocabulary.to_dict(),
                "skeleton": self.skeleton.to_dict(),
                "fps": self.fps,
                "mean": self.mean,
                "std": self.std,
                "weights": self.network.state_dict(),
                "report": self.report,
            },
        )

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> MotionClassifier:
        data = read_checkpoint(path)
        if data.get("kind") != KIND:
            raise CheckpointError(f"{path}: not a {KIND} checkpoint")
        config = ClassifierConfig(**data["config"])
        vocabulary = Vocabulary.from_dict(data["vocabulary"])
        network = _network(config, int(data["mean"].numel()), vocabulary)
        network.load_state_dict(data["weights"])
        skeleton = Skeleton.from_dict(data["skeleton"])
        return cls(
            config,
            vocabulary,
            skeleton,
            float(data["fps"]),
            data["mean"],
            data["std"],
            network,
            data["report"],
        )


def frame_inputs(motion: Motion) -> Tensor:
    """(N, 3 J' + 3) float64 per-frame inputs (module docstring); J' = skeleton.body_joints()."""
    skel = motion.skeleton
    pos = motion.global_positions()[:, skel.body_joints()].double() / skel.size()  # (N, J', 3)
    hips = _hips(skel)
    across = pos[:, hips[0]] - pos[:, hips[1]]  # right hip to left hip, (N, 3)
    heading = torch.atan2(-across[:, 2], across[:, 0])  # facing = across x up: (sin h, 0, cos h)
    ground = motion.root_positions.double() / skel.size()
    ground = torch.stack([ground[:, 0], torch.zeros_like(ground[:, 0]), ground[:, 2]], -1)
    local = _to_facing(pos - ground[:, None], heading)  # (N, J', 3)
    step = torch.zeros_like(ground)
    step[1:] = ground[1:] - ground[:-1]
    turn = torch.zeros_like(heading)
    turn[1:] = torch.remainder(heading[1:] - heading[:-1] + math.pi, 2 * math.pi) - math.pi
    if len(step) > 1:
        step[0], turn[0] = step[1], turn[1]  # frame 0 repeats frame 1's velocity
    velocity = _to_facing(step[:, None], heading)[:, 0, [0, 2]] * motion.fps  # (N, 2)
    return torch.cat([local.flatten(1), velocity, turn[:, None] * motion.fps], dim=-1)


def mirror_inputs(inputs: Tensor, skeleton: Skeleton) -> Tensor:
    """(..., D) frame inputs of the left/right-mirrored motion (exact, module docstring)."""
    body = skeleton.body_joints()
    sigma = skeleton.mirror_map()
    where = {j: i for i, j in enumerate(body)}
    perm = [where[sigma[j]] for j in body]
    joints = inputs[..., : 3 * len(body)].unflatten(-1, (len(body), 3))[..., perm, :]
    flip = torch.tensor([-1.0, 1.0, 1.0], dtype=inputs.dtype)
    rest = inputs[..., 3 * len(body) :] * torch.tensor([-1.0, 1.0, -1.0], dtype=inputs.dtype)
    return torch.cat([(joints * flip).flatten(-2), rest], dim=-1)


def _to_facing(v: Tensor, heading: Tensor) -> Tensor:
    """(N, M, 3) world vectors -> (lateral, up, forward) with forward (sin h, 0, cos h)."""
    s, c = torch.sin(heading)[:, None], torch.cos(heading)[:, None]
    x, y, z = v.unbind(-1)
    return torch.stack([c * x - s * z, y, s * x + c * z], dim=-1)


def _hips(skeleton: Skeleton) -> tuple[int, int]:
    """(left, right) hip joints as indices into body_joints(): the grandparents of the heels."""
    heel_l, _, heel_r, _ = skeleton.foot_joints()
    p = skeleton.parents
    hips = (p[p[heel_l]], p[p[heel_r]])
    if min(hips) < 0 or hips[0] == hips[1]:
        raise SkeletonError("the classifier finds facing from two distinct hip joints")
    body = skeleton.body_joints()
    return body.index(hips[0]), body.index(hips[1])


def _network(config: ClassifierConfig, inputs: int, vocabulary: Vocabulary) -> ClassifierNet:
    a, s = len(vocabulary.actions), len(vocabulary.styles)
    return ClassifierNet(inputs, config.width, a, s, config.dropout)


def train_classifier(
    corpus: Corpus, config: ClassifierConfig | None = None, progress: bool = True
) -> MotionClassifier:
    """Train on the training files' windows, keep the best check on the validation files'."""
    cfg = config or ClassifierConfig()
    train_ids, val_ids = corpus.split(cfg.val_fraction)
    vocabulary = Vocabulary.from_clip_labels(corpus.clips[i].labels for i in train_ids)
    if not vocabulary.actions or not vocabulary.styles:
        raise ValueError("the training clips need both action and style labels")
    frames, labels = _clip_inputs(corpus, train_ids, vocabulary, cfg.window)
    if not frames:
        raise ValueError(f"no training clip has {cfg.window} frames or more")
    val = _windows(*_clip_inputs(corpus, val_ids, vocabulary, cfg.window), cfg.window, cfg.hop)
    every = torch.cat(frames)
    every = torch.cat([every, mirror_inputs(every, corpus.skeleton)])
    mean, std = every.mean(dim=0), every.std(dim=0).clamp_min(1e-4)
    torch.manual_seed(cfg.seed)
    clf = MotionClassifier(
        cfg,
        vocabulary,
        corpus.skeleton,
        corpus.fps,
        mean,
        std,
        _network(cfg, every.shape[1], vocabulary),
    )
    started = time.perf_counter()
    best_step = _fit(clf, frames, labels, val, progress)
    report = {**evaluate(clf, *val), "best_step": best_step, "steps": cfg.steps}
    report["train_seconds"] = time.perf_counter() - started
    return dataclasses.replace(clf, report=report)


def _fit(
    clf: MotionClassifier,
    frames: list[Tensor],
    labels: Tensor,
    val: tuple[Tensor, Tensor],
    progress: bool,
) -> int:
    """AdamW steps on random mirrored windows; leaves the best checked weights in clf."""
    cfg, net = clf.config, clf.network
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=1e-2)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.steps)
    mirror = clf.vocabulary.mirror_ids()
    gen = torch.Generator().manual_seed(cfg.seed)
    best: tuple[int, float, dict[str, Tensor]] = (0, -1.0, {})
    bar = tqdm(range(1, cfg.steps + 1), desc="classifier", unit="step", disable=not progress)
    for step in bar:
        net.train()
        x, y = _batch(frames, labels, clf, mirror, gen)
        action, style = net(((x - clf.mean) / clf.std).transpose(1, 2))
        loss = nn.functional.cross_entropy(action, y[:, 0] - 1, ignore_index=-1)
        loss = loss + nn.functional.cross_entropy(style, y[:, 1] - 1, ignore_index=-1)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if step % cfg.eval_every == 0 or step == cfg.steps:
            figures = evaluate(clf, *val)
            score = (figures["action_accuracy"] + figures["style_accuracy"]) / 2
            if score > best[1]:
                best = (step, score, {k: v.clone() for k, v in net.state_dict().items()})
            bar.set_postfix(loss=f"{loss.item():.3f}", val=f"{score:.3f}", best=best[0])
    net.load_state_dict(best[2])
    net.eval()
    return best[0]


def _batch(
    frames: list[Tensor],
    labels: Tensor,
    clf: MotionClassifier,
    mirror: tuple[Tensor, Tensor],
    gen: torch.Generator,
) -> tuple[Tensor, Tensor]:
    """(B, W, D) raw inputs of random windows (clips drawn uniformly), half mirrored; (B, 2)."""
    w, b = clf.config.window, clf.config.batch
    clips = torch.randint(len(frames), (b,), generator=gen).tolist()
    x = torch.stack(
        [frames[c][s : s + w] for c in clips for s in [_start(frames[c], w, gen)]]
    )  # (B, W, D)
    y = labels[clips].clone()  # (B, 2)
    flip = torch.rand(b, generator=gen) < 0.5
    x[flip] = mirror_inputs(x[flip], clf.skeleton)
    y[flip, 0], y[flip, 1] = mirror[0][y[flip, 0]], mirror[1][y[flip, 1]]
    return x, y


def _start(clip: Tensor, window: int, gen: torch.Generator) -> int:
    return int(torch.randint(len(clip) - window + 1, (1,), generator=gen))


def _clip_inputs(
    corpus: Corpus, ids: list[int], vocabulary: Vocabulary, window: int
) -> tuple[list[Tensor], Tensor]:
    """Per clip of at least `window` frames: (N, D) float32 inputs; and (clips, 2) label ids."""
    kept = [i for i in ids if len(corpus.features[i]) >= window]
    frames = [
        frame_inputs(
            decode_motion(corpus.features[i].double(), corpus.skeleton, corpus.fps)
        ).float()
        for i in kept
    ]
    labels = [vocabulary.clip_ids(corpus.clips[i].labels) for i in kept]
    return frames, torch.stack(labels) if labels else torch.zeros(0, 2, dtype=torch.long)


def _windows(frames: list[Tensor], labels: Tensor, window: int, hop: int) -> tuple[Tensor, Tensor]:
    """Every whole window `hop` apart: (V, W, D) inputs and (V, 2) label ids."""
    xs = [f.unfold(0, window, hop).transpose(1, 2) for f in frames]
    ys = [labels[i].expand(len(x), 2) for i, x in enumerate(xs)]
    if not xs:
        raise ValueError(f"no validation clip has {window} frames or more")
    return torch.cat(xs), torch.cat(ys)


def evaluate(clf: MotionClassifier, windows: Tensor, labels: Tensor) -> dict[str, Any]:
    """Top-1 accuracy of real windows (B, W, D) with label ids (B, 2); per class; confusions.

    Windows whose label is null, or a name the vocabulary lacks, do not count for that kind.
    per_action[name]: accuracy, windows, and the wrong action predicted most ("confused_with")
    with its share of the class's windows.
    """
    pred = clf.predict(windows)
    out: dict[str, Any] = {"windows": len(windows)}
    for k, kind in enumerate(("action", "style")):
        truth, guess = labels[:, k], (pred.action, pred.style)[k]
        known = truth != NULL
        out[f"{kind}_accuracy"] = float((guess[known] == truth[known]).float().mean())
        out[f"per_{kind}"] = _per_class(truth[known], guess[known], clf.vocabulary.names(kind))
    return out


def _per_class(truth: Tensor, guess: Tensor, names: tuple[str, ...]) -> dict[str, Any]:
    confusion = torch.zeros(len(names) + 1, len(names) + 1, dtype=torch.long)
    confusion.index_put_((truth, guess), torch.ones_like(truth), accumulate=True)
    out = {}
    for i, name in enumerate(names, start=1):
        row = confusion[i]
        total = int(row.sum())
        if total == 0:
            continue
        wrong = row.clone()
        wrong[i] = 0
        other = int(wrong.argmax())
        out[name] = {
            "accuracy": float(row[i]) / total,
            "windows": total,
            "confused_with": names[other - 1] if wrong[other] > 0 else None,
            "confused_share": float(wrong[other]) / total,
        }
    return out


def cached_classifier(
    data: str | os.PathLike[str],
    config: ClassifierConfig | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    progress: bool = True,
) -> MotionClassifier:
    """The classifier of a data folder: trained once, then read from
    <cache>/classifier-<key>.pt, key = hash of the corpus (paths, labels, features), its fps
    and skeleton, the config and KIND. <cache> is $TEDI_CACHE_DIR (dataset.default_cache_dir)."""
    cfg = config or ClassifierConfig()
    corpus = load_corpus(data, progress=progress)
    path = Path(cache_dir or default_cache_dir()) / f"classifier-{classifier_key(corpus, cfg)}.pt"
    if path.exists():
        try:
            return MotionClassifier.load(path)
        except (CheckpointError, KeyError, TypeError, RuntimeError) as err:
            log.warning("retraining: unreadable cached classifier %s: %s", path, err)
    clf = train_classifier(corpus, cfg, progress)
    clf.save(path)
    log.info("cached the classifier at %s", path)
    return clf


def classifier_key(corpus: Corpus, config: ClassifierConfig) -> str:
    h = hashlib.sha256()
    meta = [KIND, asdict(config), corpus.fps, list(corpus.skeleton.names)]
    h.update(json.dumps(meta, sort_keys=True).encode())
    for clip, feats in zip(corpus.clips, corpus.features, strict=True):
        h.update(json.dumps([clip.path, clip.labels], sort_keys=True).encode())
        h.update(feats.contiguous().numpy().tobytes())
    return h.hexdigest()[:24]


@dataclass(frozen=True)
class LabelAccuracy:
    windows: int
    action: float | None  # share of windows whose predicted action is the requested one
    style: float | None  # the same for the style; None where none was requested


def label_accuracy(
    clf: MotionClassifier,
    motion: Motion | Tensor,
    action: str | None = None,
    style: str | None = None,
    hop: int | None = None,
) -> LabelAccuracy:
    """Share of `motion`'s windows (hop default config.hop) classified as the requested labels."""
    pred = clf.classify(motion, hop).prediction
    if len(pred.action) == 0:
        raise ValueError(f"the motion is shorter than a window ({clf.config.window} frames)")
    shares = []
    for kind, name, ids in (("action", action, pred.action), ("style", style, pred.style)):
        wanted = clf.vocabulary.id(kind, name)
        shares.append(None if name is None else float((ids == wanted).float().mean()))
    return LabelAccuracy(len(pred.action), shares[0], shares[1])


def label_shares(clf: MotionClassifier, classification: Classification) -> dict[str, Any]:
    """{"action": {name: share of windows}, "style": {...}}, most frequent first."""
    out: dict[str, Any] = {}
    pred = classification.prediction
    for kind, ids in (("action", pred.action), ("style", pred.style)):
        counts = torch.bincount(ids, minlength=len(clf.vocabulary.names(kind)) + 1)
        order = counts.argsort(descending=True).tolist()
        out[kind] = {
            clf.vocabulary.names(kind)[i - 1]: int(counts[i]) / max(1, len(ids))
            for i in order
            if i != NULL and counts[i] > 0
        }
    return out


def frames_until_agreement(
    clf: MotionClassifier,
    motion: Motion | Tensor,
    switch_frame: int,
    action: str,
    hold: int = 1,
    until: int | None = None,
) -> int | None:
    """Frames after a label switch until the classifier says the new action.

    Windows are taken at every frame (hop 1) and each speaks for its END frame e (it has seen
    frames e - W + 1 .. e only). The answer is e - switch_frame for the first window with
    e >= switch_frame whose predicted action is `action` and whose next hold - 1 windows agree
    too; None if no such window ends before `until` (e.g. the next switch; default the end).
    0 therefore means the window ending on the switch frame already says the new action.
    """
    wanted = clf.vocabulary.id("action", action)
    return clf.classify(motion, hop=1).frames_until(wanted, switch_frame, hold, until)
