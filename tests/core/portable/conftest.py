"""Tiny seeded models exported once per session (an export takes seconds), for the portable
tests: each fixture is the model and the folder of its denoiser.onnx and denoiser.json."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from tedi_core.model.advice import SamplingAdvice
from tedi_core.model.checkpoint import TediModel
from tedi_core.portable.export import export_denoiser
from tests.helpers.models import conditioned_model, tiny_model

Exported = tuple[TediModel, Path]

# the bundled model's kind of advice on the tiny models: hot levels from 8 of K = 16, a 5 Hz
# low-pass of half-width 3 for the plain model, a Gaussian of half-width 2 and guidance 3 for
# the labelled ones
PLAIN_ADVICE = SamplingAdvice(temperature=1.25, hot_from=8, smoothing=3, smoothing_cutoff=5.0)
LABELLED_ADVICE = SamplingAdvice(temperature=1.25, hot_from=8, smoothing=2, guidance=3.0)


def _export(factory: pytest.TempPathFactory, name: str, model: TediModel) -> Exported:
    folder = factory.mktemp(name)
    export_denoiser(model, folder)
    return model, folder


@pytest.fixture(scope="session")
def plain(tmp_path_factory: pytest.TempPathFactory) -> Exported:
    """tiny_model(): target "v", world root frame, a root height of 90, unconditioned."""
    model = dataclasses.replace(tiny_model(), advice=PLAIN_ADVICE)
    return _export(tmp_path_factory, "plain", model)


@pytest.fixture(scope="session")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> Exported:
    """conditioned_model(): target "x0", world root frame, labels."""
    model = dataclasses.replace(conditioned_model(), advice=LABELLED_ADVICE)
    return _export(tmp_path_factory, "labelled", model)


@pytest.fixture(scope="session")
def heading(tmp_path_factory: pytest.TempPathFactory) -> Exported:
    """conditioned_model() read as target "skip" with the heading root frame."""
    base = conditioned_model()
    config = dataclasses.replace(base.config, target="skip", root_frame="heading")
    model = dataclasses.replace(base, config=config, advice=LABELLED_ADVICE)
    return _export(tmp_path_factory, "heading", model)
