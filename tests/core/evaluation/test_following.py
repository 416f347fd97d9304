"""How well a model follows guides and trajectories (evaluation/following.py)."""

from __future__ import annotations

import math

import pytest
import torch

from tedi_core.data.primer import primer_from_motion
from tedi_core.evaluation.following import (
    PATH_FRAMES,
    PATH_RADIUS,
    PATH_SPEED,
    circle_path,
    guide_run,
    relative_positions,
    trajectory_run,
)
from tests.helpers.models import tiny_model
from tests.helpers.synthetic import synthetic_clip


def test_circle_path_starts_at_its_start_and_walks_the_circle_at_walking_speed() -> None:
    start, size, fps = torch.tensor([3.0, -2.0]), 80.0, 30.0
    path = circle_path(start, size, fps, 100)
    assert path.shape == (100, 2) and path.dtype == torch.float64
    torch.testing.assert_close(path[0], start.double())
    centre = start.double() + torch.tensor([PATH_RADIUS * size, 0.0], dtype=torch.float64)
    radius = (path - centre).norm(dim=-1)
    torch.testing.assert_close(radius, torch.full_like(radius, PATH_RADIUS * size))
    step = (path[1:] - path[:-1]).norm(dim=-1)  # chords, a hair under the arc
    assert float(step.min()) == pytest.approx(PATH_SPEED * size / fps, rel=1e-3)


def test_relative_positions_put_the_root_at_zero_whatever_the_path() -> None:
    motion = synthetic_clip(10, 30.0, 0)
    rel = relative_positions(motion)
    body = motion.skeleton.body_joints()
    assert rel.shape == (10, len(body), 3)
    root = body.index(motion.skeleton.root)
    torch.testing.assert_close(rel[:, root], torch.zeros(10, 3, dtype=rel.dtype))


def test_a_guide_and_a_path_are_scored_on_a_tiny_model() -> None:
    model = tiny_model()
    primer = primer_from_motion(synthetic_clip(20, 30.0, 1))
    guide = primer_from_motion(synthetic_clip(12, 30.0, 2))
    scores = guide_run(model, primer, guide, seed=0)
    assert scores["frames"] == 12
    assert all(math.isfinite(v) and v >= 0 for v in scores.values())
    path = trajectory_run(model, primer, seed=0)
    assert path["frames"] == PATH_FRAMES
    assert path["path_length"] == pytest.approx(PATH_SPEED * PATH_FRAMES / 30.0)
    assert path["path_error_max"] >= path["path_error_mean"] >= 0
    assert path["shape_error_mean"] <= path["shape_error_max"]
