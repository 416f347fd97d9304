"""The network as a TorchScript trace, for serving: the same x0, with the GIL released throughout.

An eager forward pass is many small kernels, and between two of them the Python interpreter
runs the module code, holding the GIL. In a server, other threads want the GIL too (the event
loop encoding and sending frames, the decoder thread): each time one of them holds it when a
kernel ends, the engine thread waits, up to the interpreter's switch interval
(`sys.getswitchinterval()`). A traced network runs its whole graph in C++ with the GIL released,
so busy threads beside it barely slow it down, and alone it is as fast as the eager one
(figures: docs/reliability.md, "Threads").

Only the inference path with a cached `LevelConditioning` is traced (the sampler's steady and
guided steps); anything else (levels, labels, gradients) runs the eager network. The trace
shares the network's parameters, so it follows weight changes, and it generalises over batch
sizes (the tests check it bit for bit against the eager network in float32). One trace is kept
per device, dtype and autocast state, made on first use. It runs without TorchScript's
optimising executor, which profiles the first calls of every new input shape (a new batch size,
as sessions join and leave): those calls are much slower than a steady step, a latency
spike for every session at once, and the optimised graph is only a little faster after them.

TorchScript is deprecated from torch 2.13 on (its warning is silenced here), and the project pins
torch below 2.14. Its successors do not do this job on a CPU server: a `torch.export` program
runs op by op in Python, and AOTInductor needs a C++ compiler where the server runs. Should the
trace ever fail, the network runs eagerly (logged once): slower beside busy threads, same frames.
"""

from __future__ import annotations

import logging
import warnings

import torch
from torch import Tensor, nn

from tedi_core.model.unet import LevelConditioning, Unet1D

log = logging.getLogger("tedi_core.model.traced")


class _Films(nn.Module):
    """The network's cached-conditioning call with plain tensor arguments, as tracing needs."""

    def __init__(self, network: Unet1D, num_frames: int) -> None:
        super().__init__()
        self.network = network
        self.num_frames = num_frames

    def forward(self, x: Tensor, films: list[Tensor]) -> Tensor:
        return self.network(x, cond=LevelConditioning(tuple(films), self.num_frames))


class TracedNetwork(nn.Module):
    """Calls like the Unet1D it wraps; `network(x, cond=cond)` at inference runs a trace."""

    def __init__(self, network: Unet1D) -> None:
        super().__init__()
        self.network = network
        self._traces: dict[tuple[object, ...], torch.jit.ScriptModule | None] = {}

    def forward(
        self,
        x: Tensor,
        levels: Tensor | None = None,
        *,
        cond: LevelConditioning | None = None,
        labels: Tensor | None = None,
    ) -> Tensor:
        if cond is None or levels is not None or labels is not None or torch.is_grad_enabled():
            return self.network(x, levels, cond=cond, labels=labels)
        self.network._conditioning(x, None, cond, None)  # the eager network's checks and errors
        films = list(cond.films)
        device = x.device.type
        key = (
            x.device,
            x.dtype,
            torch.is_autocast_enabled(device),
            torch.get_autocast_dtype(device),
            len(films),
            cond.num_frames,
            self.network.training,
        )
        if key not in self._traces:
            self._traces[key] = self._trace(x, films, cond.num_frames)
        trace = self._traces[key]
        if trace is None:
            return self.network(x, cond=cond)
        with torch.jit.optimized_execution(False):  # no profiling runs at each new batch size
            out: Tensor = trace(x, films)
        return out

    def _trace(self, x: Tensor, films: list[Tensor], frames: int) -> torch.jit.ScriptModule | None:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", torch.jit.TracerWarning)  # the checks, done above
                warnings.simplefilter("ignore", DeprecationWarning)  # see the module docstring
                return torch.jit.trace(_Films(self.network, frames), (x, films), check_trace=False)
        except Exception:  # any failure of the tracer: serve eagerly rather than not at all
            log.warning("tracing the network failed; it runs eagerly", exc_info=True)
            return None
