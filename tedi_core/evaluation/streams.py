"""Many labelled streams of a conditioned model, stepped as one batch and decoded as sent.

The benchmarks of action and style control (bench/labels.py, bench/pace.py,
bench/smoothing.py) read streams as the server sends them: the checkpoint's sampling advice
(or an override of it, `with_advice`), foot lock on. `run_streams` steps any batch of streams
with the offline generator's loop (sampling/generate.py, `emitted_features`), so a stream here
is the stream `generate_features` gives for the same seed and labels: bit for bit alone, up to
the last float bits in a batch.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Sequence

from torch import Tensor
from tqdm import tqdm

from tedi_core.data.motion import Motion
from tedi_core.model.checkpoint import TediModel, load_model
from tedi_core.sampling.footlock import FootLockConfig
from tedi_core.sampling.generate import decode_generated, emitted_features
from tedi_core.sampling.sampler import RollingSampler, Stream


def with_advice(model: TediModel, spec: str) -> TediModel:
    """`model` with its sampling advice overridden by "key=value,..." (SamplingAdvice fields).

    Raises ValueError for an unknown key or a value the advice refuses."""
    return dataclasses.replace(model, advice=model.advice.overridden(spec))


def load_advised(checkpoint: str | None, advice: str | None = None) -> TediModel:
    """The conditioned model of `checkpoint` (None: the bundled one), its sampling advice
    overridden by `advice` where given.

    Raises ValueError for a bad override or a model trained without labels."""
    model = load_model(checkpoint)
    if advice:
        model = with_advice(model, advice)
    if not model.config.vocabulary:
        raise ValueError("the model was trained without labels")
    return model


def ids(model: TediModel, action: str | None, style: str | None = None) -> Tensor:
    """(2,) long: the label ids of `action` and `style` in the model's vocabulary."""
    return model.config.vocabulary.encode(action, style)


def run_streams(
    sampler: RollingSampler,
    streams: Sequence[Stream],
    frames: int,
    desc: str | None = None,
) -> list[Motion]:
    """The first `frames` emitted frames of every stream, stepped as one batch, decoded and
    foot-locked as the server sends them; `desc` labels a progress bar on stderr (None: none)."""
    model = sampler.model
    with tqdm(
        total=frames * len(streams),
        desc=desc,
        unit="frame",
        file=sys.stderr,
        disable=desc is None,
    ) as bar:
        features = emitted_features(sampler, streams, frames, bar.update)
    return [decode_generated(model, f, None, FootLockConfig()) for f in features]
