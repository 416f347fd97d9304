"""The network as an ONNX Runtime session, for serving: the same x0 within float32 rounding,
faster on a CPU, with the GIL released for the whole pass.

An eager forward pass is many small kernels, and between two of them the Python interpreter
runs the module code, holding the GIL: a server's other threads (the event loop encoding and
sending frames, the decoder thread) then stall the engine thread between kernels. ONNX Runtime
runs the whole graph in C++ with the GIL released, and on the project's AVX2 CPUs its kernels
are faster than torch's at the batch sizes a server steps (docs/reliability.md, "Backend").

Only the inference path with a cached `LevelConditioning` runs in ONNX Runtime (the sampler's
steady and guided steps: x and the per-block FiLM tensors in, the network's output out);
anything else (levels or labels given, gradients, bfloat16 autocast, a GPU tensor) runs the
eager network, so warm-up steps and training are untouched. Outputs differ from the eager
network's in the last float32 bits (tests/helpers/tolerances.py, ONE_PASS), and like any CPU
kernel they may depend on the batch size; on one batch they are the same run to run.

The graph is exported from the network when an OnnxNetwork is made (torch.onnx: seconds, not
milliseconds; docs/reliability.md) and cached on disk under the digest of the network's
weights and shape (`cache_dir()`: onnx/ under TEDI_CACHE_DIR, else ~/.cache/tedi-stream; a
temporary folder where that cannot be written), so a server starts from the cache the second
time. The graph is for the network's weights at that moment: make a new OnnxNetwork after
training them.

Engines without torch get another graph, the whole x0 estimate (network, target
parametrisation and heading frame) from the buffer, its levels and its labels
(tedi_core/portable/, docs/in-engine.md); it is exported with `export_graph` too.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import threading
import warnings
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from tedi_core.data.dataset import default_cache_dir
from tedi_core.model.unet import LevelConditioning, Unet1D

log = logging.getLogger("tedi_core.model.onnx")

OPSET = 18
MAX_BATCH = 1024  # the largest batch the exported graph declares
FILM_CACHE = 8  # film sets expanded to a batch, kept for the next steps


def cache_dir() -> Path:
    """Where exported graphs are kept: onnx/ in the project's cache ($TEDI_CACHE_DIR, else
    ~/.cache/tedi-stream)."""
    return default_cache_dir() / "onnx"


def network_digest(network: nn.Module, *extra: object) -> str:
    """A hex digest of the network's weights, their names and shapes, and `extra` (e.g. K)."""
    h = hashlib.sha256()
    h.update(json.dumps([repr(e) for e in extra]).encode())
    for name, value in network.state_dict().items():
        t = value.detach().cpu().contiguous()
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)}".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()[:32]


class _Films(nn.Module):
    """The network's cached-conditioning call with plain tensor arguments, as export needs."""

    def __init__(self, network: Unet1D, num_frames: int) -> None:
        super().__init__()
        self.network = network
        self.num_frames = num_frames

    def forward(self, x: Tensor, films: list[Tensor]) -> Tensor:
        return self.network(x, cond=LevelConditioning(tuple(films), self.num_frames))


def _write_atomically(path: Path, write: Any) -> None:
    """`write(tmp_path)`, then rename onto `path`: a reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".part", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o644)  # mkstemp's file is the owner's alone; the result is not secret
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def export_graph(module: nn.Module, args: tuple[Any, ...], path: Path, **kwargs: Any) -> None:
    """torch.onnx.export (the dynamo exporter, opset OPSET) of `module` at example `args` into
    `path`, written atomically, quietly; `kwargs` go to the exporter (dynamic_shapes, names)."""

    def write(tmp: Path) -> None:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")  # the exporter's deprecation and tracer chatter
            logging.getLogger("torch.onnx").setLevel(logging.ERROR)
            torch.onnx.export(
                module,
                args,
                str(tmp),
                dynamo=True,
                opset_version=OPSET,
                verbose=False,
                external_data=False,  # one self-contained file: the weights are a few MB
                **kwargs,
            )

    _write_atomically(path, write)


def export_network(network: Unet1D, num_frames: int, path: str | os.PathLike[str]) -> Path:
    """Write the network's cached-conditioning pass as ONNX: inputs "x" (B, C, K) and "film0"..
    (B, 2 ch, K / 2**r) float32, output "out" (B, C, K); B is dynamic."""
    network.check_length(num_frames)
    was_training = network.training
    network.eval()
    try:
        films = network.embed_levels(torch.zeros(1, num_frames, dtype=torch.long)).films
        batch = 2  # an example batch over 1, so that the exporter keeps it symbolic
        x = torch.zeros(batch, network.config.channels, num_frames)
        example = [f.detach().expand(batch, *f.shape[1:]).contiguous() for f in films]
        dim = torch.export.Dim("batch", min=1, max=MAX_BATCH)
        export_graph(
            _Films(network, num_frames),
            (x, example),
            Path(path),
            dynamic_shapes=({0: dim}, [{0: dim} for _ in example]),
            input_names=["x", *(f"film{i}" for i in range(len(example)))],
            output_names=["out"],
        )
    finally:
        network.train(was_training)
    return Path(path)


def session_options(threads: int = 1) -> Any:
    """ONNX Runtime options for one engine thread: `threads` intra-op threads, no inter-op
    pool, and no spinning between runs (a spinning pool would burn the core the event loop
    and the decoder need)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = max(1, threads)
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    options.log_severity_level = 3  # errors only
    return options


class OnnxNetwork(nn.Module):
    """Calls like the Unet1D it wraps; `network(x, cond=cond)` at inference runs ONNX Runtime.

    `num_frames` is the K the graph is exported for; `threads` ONNX Runtime's intra-op threads;
    `cache` the folder of exported graphs (default cache_dir()).
    """

    def __init__(
        self,
        network: Unet1D,
        num_frames: int,
        threads: int = 1,
        cache: str | os.PathLike[str] | None = None,
    ) -> None:
        super().__init__()
        import onnxruntime as ort  # a server dependency; the core imports it only here

        self.network = network
        self.num_frames = num_frames
        name = f"network-{network_digest(network, num_frames, OPSET, torch.__version__)}.onnx"
        self.path = Path(cache_dir() if cache is None else cache) / name
        if not self.path.exists():
            log.info("exporting the network to ONNX (%s)", self.path)
            try:
                export_network(network, num_frames, self.path)
            except OSError as err:  # a read-only home: the graph lives for this process only
                self.path = Path(tempfile.gettempdir()) / "tedi-onnx" / name
                log.warning(
                    "cannot write %s (%s); exporting to %s", self.path.parent, err, self.path
                )
                if not self.path.exists():
                    export_network(network, num_frames, self.path)
        self.session = ort.InferenceSession(
            str(self.path), session_options(threads), providers=["CPUExecutionProvider"]
        )
        self.film_names = [i.name for i in self.session.get_inputs()][1:]
        self._expanded: OrderedDict[tuple[int, int], tuple[tuple[Tensor, ...], list[Any]]] = (
            OrderedDict()
        )
        self._lock = threading.Lock()  # the film cache; runs themselves may overlap

    def forward(
        self,
        x: Tensor,
        levels: Tensor | None = None,
        *,
        cond: LevelConditioning | None = None,
        labels: Tensor | None = None,
    ) -> Tensor:
        if (
            cond is None
            or levels is not None
            or labels is not None
            or torch.is_grad_enabled()
            or x.device.type != "cpu"
            or torch.is_autocast_enabled("cpu")
            or x.dtype != torch.float32
            or cond.num_frames != self.num_frames
            or self.network.training
        ):
            return self.network(x, levels, cond=cond, labels=labels)
        self.network._conditioning(x, None, cond, None)  # the eager network's checks and errors
        if len(cond.films) != len(self.film_names):
            raise ValueError(
                f"cond has {len(cond.films)} films, the graph takes {len(self.film_names)}"
            )
        feed = {"x": np.ascontiguousarray(x.detach().numpy())}
        feed.update(zip(self.film_names, self._films(cond.films, x.shape[0]), strict=True))
        (out,) = self.session.run(["out"], feed)
        return torch.from_numpy(out)

    def _films(self, films: tuple[Tensor, ...], batch: int) -> list[Any]:
        """The films as (batch, ...) arrays: a (1, ...) set broadcast to the batch is kept, so
        the steady staircase of a batch is expanded once, not every step."""
        if films[0].shape[0] == batch:
            return [np.ascontiguousarray(f.detach().float().numpy()) for f in films]
        key = (id(films), batch)
        with self._lock:
            hit = self._expanded.get(key)
            if hit is not None and hit[0] is films:
                self._expanded.move_to_end(key)
                return hit[1]
        arrays = [
            np.ascontiguousarray(np.broadcast_to(f.detach().float().numpy(), (batch, *f.shape[1:])))
            for f in films
        ]
        with self._lock:
            self._expanded[key] = (films, arrays)
            if len(self._expanded) > FILM_CACHE:
                self._expanded.popitem(last=False)
        return arrays
