"""A labelled tiny model and a classifier whose verdict is known, for the label-run tests."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import pytest
import torch

from tedi_core.data.motion import Motion
from tedi_core.evaluation.classifier import (
    ClassifierConfig,
    ClassifierNet,
    MotionClassifier,
    frame_inputs,
)
from tedi_core.model.checkpoint import TediModel
from tests.helpers.models import VOCAB, conditioned, tiny_model
from tests.helpers.synthetic import legged_skeleton

SureClassifier = Callable[[TediModel, str], MotionClassifier]


@pytest.fixture()
def labelled_model() -> Callable[[float], TediModel]:
    """A tiny model conditioned on VOCAB, on the legged skeleton (the classifier finds its hips,
    the foot lock its legs), streaming at `fps`: at 2 fps a minute is 120 frames."""

    def make(fps: float = 30.0) -> TediModel:
        model = conditioned(tiny_model(skeleton=legged_skeleton()), VOCAB)
        return dataclasses.replace(model, config=dataclasses.replace(model.config, fps=fps))

    return make


@pytest.fixture()
def sure_classifier() -> SureClassifier:
    """A classifier of `model`'s skeleton, fps and labels that calls every window `action`
    (and the first style), whatever it sees."""

    def make(model: TediModel, action: str) -> MotionClassifier:
        config = ClassifierConfig()
        vocabulary = model.config.vocabulary
        inputs = frame_inputs(_rest_pose(model, frames=4)).shape[1]  # only the width counts
        net = ClassifierNet(
            inputs, config.width, len(vocabulary.actions), len(vocabulary.styles), 0.0
        )
        with torch.no_grad():
            for p in net.parameters():
                p.zero_()
            net.action.bias[vocabulary.id("action", action) - 1] = 1.0  # column 0 is "none"
        mean, std = torch.zeros(inputs), torch.ones(inputs)
        return MotionClassifier(
            config, vocabulary, model.skeleton, model.config.fps, mean, std, net
        )

    return make


def _rest_pose(model: TediModel, frames: int) -> Motion:
    """`frames` of the rest pose of `model`'s skeleton, the root standing at the origin."""
    joints = model.skeleton.num_joints
    rotations = torch.eye(3, dtype=torch.float64).expand(frames, joints, 3, 3).clone()
    root = torch.zeros(frames, 3, dtype=torch.float64)
    return Motion(model.skeleton, rotations, root, model.config.fps)
