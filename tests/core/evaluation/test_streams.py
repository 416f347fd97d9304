"""Labelled streams of a conditioned model as the benchmarks read them (evaluation/streams.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from tedi_core.evaluation.streams import ids, load_advised, run_streams, with_advice
from tedi_core.model.advice import SamplingAdvice
from tedi_core.sampling.footlock import FootLockConfig
from tedi_core.sampling.generate import emitted_features, generate_features, generate_motion
from tedi_core.sampling.sampler import RollingSampler
from tests.helpers.checkpoints import save_model
from tests.helpers.models import TINY_VOCAB, conditioned, tiny_conditioned_model, tiny_model
from tests.helpers.synthetic import legged_skeleton
from tests.helpers.tolerances import STREAM_FEATURES, STREAM_ROTATIONS

LOCK = FootLockConfig()  # the server's foot lock, as run_streams decodes


def test_run_streams_gives_a_stream_the_motion_generate_gives_for_its_seed() -> None:
    model = conditioned(tiny_model(skeleton=legged_skeleton()), TINY_VOCAB)  # foot lock chains
    sampler = RollingSampler(model, 2)
    motion = run_streams(sampler, [sampler.start(3, labels=ids(model, "walk", "happy"))], 25)[0]
    labels = ids(model, "walk", "happy")
    alone = generate_motion(model, 25, 3, frames_per_step=2, labels=labels, foot_lock=LOCK)
    assert motion.num_frames == 25
    assert torch.equal(motion.rotations, alone.rotations)  # one stepping loop: bit for bit
    assert torch.equal(motion.root_positions, alone.root_positions)


def test_run_streams_steps_a_batch_whose_streams_match_their_lone_runs() -> None:
    model = conditioned(tiny_model(skeleton=legged_skeleton()), TINY_VOCAB)
    sampler = RollingSampler(model, 2)
    plan = [(3, "walk", "happy"), (4, "run", None), (5, None, None)]
    streams = [sampler.start(seed, labels=ids(model, a, st)) for seed, a, st in plan]
    motions = run_streams(sampler, streams, 25, "streams")
    for (seed, action, style), motion in zip(plan, motions, strict=True):
        labels = ids(model, action, style)
        alone = generate_motion(model, 25, seed, frames_per_step=2, labels=labels, foot_lock=LOCK)
        # a batch changes the network's float32 sums in the last bits only (tolerances.py)
        torch.testing.assert_close(motion.rotations, alone.rotations, **STREAM_ROTATIONS)
        torch.testing.assert_close(motion.root_positions, alone.root_positions, atol=1e-3, rtol=0)


def test_emitted_features_stops_each_stream_at_its_frames_and_counts_them() -> None:
    model = tiny_conditioned_model()
    sampler = RollingSampler(model, 4)
    streams = [sampler.start(seed) for seed in (0, 1)]
    counted: list[int] = []
    features = emitted_features(sampler, streams, 10, counted.append)
    assert [f.shape for f in features] == [(10, model.layout.channels)] * 2
    assert counted == [4] * 6  # whole steps of s = 4 frames, three per stream
    alone = generate_features(model, 10, 1, frames_per_step=4)
    torch.testing.assert_close(features[1], alone, **STREAM_FEATURES)
    with pytest.raises(ValueError, match="at least 1"):
        emitted_features(sampler, streams, 0)


def test_ids_are_the_vocabulary_ids_of_action_and_style() -> None:
    model = tiny_conditioned_model()
    assert ids(model, "walk", "tired").tolist() == [2, 2]  # 0 is "no label" in both rows
    assert ids(model, "run").tolist() == [1, 0]


def test_with_advice_overrides_the_named_fields_only() -> None:
    model = tiny_conditioned_model(guidance=2.0)
    advised = with_advice(model, "temperature=1.4, smoothing=3")
    assert advised.advice == SamplingAdvice(temperature=1.4, smoothing=3, guidance=2.0)
    assert model.advice.temperature == SamplingAdvice().temperature  # the model is unchanged
    assert advised.network is model.network


@pytest.mark.parametrize(
    ("spec", "message"),
    [("speed=2", "KEY=VALUE"), ("temperature", "KEY=VALUE"), ("smoothing=1.5", "whole number")],
)
def test_with_advice_refuses_unknown_keys_and_bad_values(spec: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        with_advice(tiny_conditioned_model(), spec)


def test_load_advised_reads_the_checkpoint_with_its_advice_overridden(tmp_path: Path) -> None:
    path = save_model(tiny_conditioned_model(smoothing=2), tmp_path / "model.pt")
    model = load_advised(path, "guidance=3")
    assert model.config.vocabulary == TINY_VOCAB
    assert (model.advice.smoothing, model.advice.guidance) == (2, 3.0)
    assert load_advised(path).advice.guidance == SamplingAdvice().guidance


def test_load_advised_refuses_a_model_without_labels_and_a_bad_override(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="without labels"):
        load_advised(save_model(tiny_model(), tmp_path / "plain.pt"))
    labelled = save_model(tiny_conditioned_model(), tmp_path / "labelled.pt")
    with pytest.raises(ValueError, match="not a number"):
        load_advised(labelled, "guidance=lots")
