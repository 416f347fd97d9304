from __future__ import annotations

import csv
import os
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from tedi_core.data.dataset import load_corpus
from tedi_core.data.labels import Vocabulary
from tedi_core.model.advice import SamplingAdvice
from tedi_core.model.checkpoint import load_model, read_checkpoint, save_checkpoint
from tedi_core.model.config import ModelConfig, TrainConfig, read_config
from tedi_core.model.distributed import DistInfo
from tedi_core.model.gaits import gaits_of
from tedi_core.model.schedule import staircase
from tedi_core.model.train import Trainer, chained_labels, lr_factor, sample_training_levels
from tests.helpers.training import TINY, trainer


def test_levels_are_drawn_per_sample_from_random_and_staircase_schedules() -> None:
    cfg = ModelConfig(
        window=16, unet=read_config(None, 10)[0].unet.__class__(channels=10, num_levels=16)
    )
    gen = torch.Generator().manual_seed(0)
    levels = sample_training_levels(512, cfg, p_random=0.5, shared=False, generator=gen)
    assert levels.shape == (512, 16) and levels.min() >= 0 and levels.max() < 16
    stairs = {tuple(staircase(16, s).tolist()) for s in (1, 2, 4)}
    is_stair = [tuple(row.tolist()) in stairs for row in levels]
    assert 0.4 < sum(is_stair) / 512 < 0.6  # p = 1/2, one draw per sample
    seen = {tuple(row.tolist()) for row, s in zip(levels, is_stair, strict=True) if s}
    assert seen == stairs  # every trained frames-per-step staircase appears
    all_random = sample_training_levels(64, cfg, p_random=1.0, shared=False, generator=gen)
    assert not any(tuple(r.tolist()) in stairs for r in all_random)
    shared = sample_training_levels(64, cfg, p_random=1.0, shared=True, generator=gen)
    assert torch.all(shared == shared[:, :1])


def test_a_chained_window_labels_each_clip_or_when_relabelled_only_the_second() -> None:
    walk, back = torch.tensor([3, 7]), torch.tensor([5, 1])  # (action, style) of clips A and B
    own = chained_labels(walk, back, a=10, k=32, relabelled=False)
    assert own.shape == (2, 32)
    assert (own[:, :10] == walk[:, None]).all() and (own[:, 10:] == back[:, None]).all()
    drifted = chained_labels(walk, back, a=10, k=32, relabelled=True)
    assert (drifted == back[:, None]).all()
    with pytest.raises(ValueError, match="relabel"):
        TrainConfig(relabel=1.5)


def test_learning_rate_warms_up_then_decays() -> None:
    cfg = TrainConfig(steps=100, warmup_steps=10, lr_min_ratio=0.1)
    assert lr_factor(0, cfg) == pytest.approx(0.1)
    assert lr_factor(9, cfg) == pytest.approx(1.0)
    assert lr_factor(100, cfg) == pytest.approx(0.1)
    assert lr_factor(55, cfg) == pytest.approx(0.55)


def test_training_steps_lower_the_loss_on_a_fixed_batch(
    run_setup: tuple[Path, Path], tmp_path: Path
) -> None:
    t = trainer(
        *run_setup,
        tmp_path / "run",
        lr=3e-3,
        warmup_steps=1,
        steps=60,
        w_fk=0.0,
        w_foot=0.0,
        p_random=1.0,
    )
    x0 = next(t._batches())
    t.generator.manual_seed(0)
    first = float(t._train_step(t.network, x0).total)
    for _ in range(60):
        t.generator.manual_seed(0)  # the same levels and noise each time: a fixed batch
        last = float(t._train_step(t.network, x0).total)
        t.step += 1
    assert last < 0.7 * first, (first, last)


def test_run_logs_checkpoints_and_resumes(run_setup: tuple[Path, Path], tmp_path: Path) -> None:
    out = tmp_path / "run"
    trainer(*run_setup, out, steps=4).run()
    assert {p.name for p in out.iterdir()} >= {"train.csv", "loss.png", "last.pt", "model.pt"}
    assert load_model(out / "model.pt").step == 4
    resumed = trainer(*run_setup, out, steps=6)
    resumed.run(resume=True)
    assert resumed.step == 6
    with (out / "train.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["step"]) for r in rows] == [2, 4, 6]
    assert rows[1]["val_loss"] and float(rows[1]["val_loss"]) > 0
    model = load_model(out / "model.pt")
    assert model.step == 6 and model.metadata["data_fingerprint"] == resumed.fingerprint
    with (out / "train.csv").open("a") as fh:  # steps logged after the last checkpoint...
        fh.write("8,0,0,0.5\n")
    again = trainer(*run_setup, out, steps=8)
    again.run(resume=True)  # ... are trained again and logged once
    with (out / "train.csv").open() as fh:
        assert [int(r["step"]) for r in csv.DictReader(fh)] == [2, 4, 6, 8]


GLOO_ABORT = "terminate called without an active exception"


@pytest.mark.slow
def test_torchrun_with_two_processes_keeps_replicas_identical(
    run_setup: tuple[Path, Path], tmp_path: Path
) -> None:
    data, config = run_setup
    out = tmp_path / "ddp"
    env = {**os.environ, "TEDI_CACHE_DIR": str(tmp_path / "cache"), "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node=2",
        "--standalone",
        "-m",
        "tedi_core.cli.train",
        "--data",
        str(data),
        "--out",
        str(out),
        "--config",
        str(config),
        "--steps",
        "3",
        "--no-progress",
        "--device",
        "cpu",
    ]
    result = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    if result.returncode != 0 and GLOO_ABORT in result.stderr:
        # a rank can die of an exception thrown in one of gloo's own threads, which aborts
        # the process with GLOO_ABORT (pytorch/gloo#514 reports one such abort); seen in this
        # project's clean-clone runs. Once more, from scratch; any other failure, or the same
        # twice, fails the test.
        shutil.rmtree(out, ignore_errors=True)
        result = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-3000:]
    digests = (out / "replicas.txt").read_text().split("\n")[:2]
    assert len(digests) == 2 and digests[0].split(": ")[1] == digests[1].split(": ")[1]
    assert load_model(out / "model.pt").step == 3


def test_a_conditioned_warm_start_begins_as_the_model_it_starts_from(
    run_setup: tuple[Path, Path], tmp_path: Path
) -> None:
    """Labels from the clips' .json, zero label tables at step 0, sampling advice kept, and
    trained label tables that change the output after a few steps."""
    data, config = run_setup
    first = tmp_path / "first"
    trainer(data, config, first, steps=2).run()
    advised = {"temperature": 1.25, "smoothing": 3}
    payload = read_checkpoint(first / "model.pt")
    payload["metadata"]["sampling"] = advised
    save_checkpoint(first / "model.pt", payload)
    conditioned = tmp_path / "conditioned.toml"
    conditioned.write_text(TINY.replace("[unet]", "conditioned = true\n[unet]"))
    corpus = load_corpus(data, cache_dir=tmp_path / "cache", progress=False)
    train_ids, _ = corpus.split(0.3)
    vocab = Vocabulary.from_clip_labels(corpus.clips[i].labels for i in train_ids)
    assert vocab.actions == ("walk",) and set(vocab.styles) <= {"s0", "s1", "s2"}
    model_cfg, train_cfg = read_config(conditioned, channels=49, vocabulary=vocab)
    train_cfg = TrainConfig(**{**train_cfg.to_dict(), "steps": 6, "init": str(first / "model.pt")})
    warm = Trainer(
        corpus, model_cfg, train_cfg, tmp_path / "warm", DistInfo(), torch.device("cpu"), False
    )
    before = load_model(first / "model.pt")
    x = torch.randn(2, 49, 16)
    levels = staircase(16, 1)[None].expand(2, 16)
    labels = torch.ones(2, 2, 16, dtype=torch.long)
    with torch.no_grad():
        torch.testing.assert_close(
            warm.network(x, levels, labels=labels), before.network(x, levels), rtol=0, atol=0
        )
    warm.run()
    after = load_model(tmp_path / "warm" / "model.pt")
    assert after.config.vocabulary == vocab and after.advice == SamplingAdvice.from_dict(advised)
    walks = [
        float(corpus.features[i][:, :2].double().norm(dim=1).mean()) * corpus.fps
        for i in range(len(corpus.clips))
        if corpus.features[i].shape[0] >= 60
    ]
    table = gaits_of(after.metadata)  # the walks' median ground speed, in sizes/s
    assert table is not None and list(table.speeds) == ["walk"]
    assert table.speeds["walk"] * corpus.skeleton.size() == pytest.approx(statistics.median(walks))
    with torch.no_grad():
        with_labels = after.network(x, levels, labels=labels)
        assert not torch.allclose(with_labels, after.network(x, levels))


def test_balance_evens_the_draws_of_actions_and_still_windows_stay_rarer(
    run_setup: tuple[Path, Path], tmp_path: Path
) -> None:
    t = trainer(*run_setup, tmp_path / "run", balance=1.0, still_weight=0.5)
    t.train_labels = [torch.tensor([1, 0]), torch.tensor([2, 0])]  # clip 0 walks, clip 1 runs
    t.train_speeds = [torch.ones(40), torch.zeros(40)]  # clip 1 stands still throughout
    index = [(0, 0), (0, 4), (0, 8), (1, 0)]  # three walking windows, one running
    weights = t._window_weights(index)
    assert weights[:3].sum() == pytest.approx(1.0)  # one action's windows weigh 1 in all
    assert weights[3] == pytest.approx(0.5)  # ... times still_weight for a still one
    t.cfg = TrainConfig(**{**t.cfg.to_dict(), "balance": 0.5, "still_weight": 1.0})
    assert t._window_weights(index).tolist() == pytest.approx([3**-0.5] * 3 + [1.0])
    with pytest.raises(ValueError, match="balance"):
        TrainConfig(balance=1.5)
