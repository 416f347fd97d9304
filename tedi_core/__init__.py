"""TEDi core: motion data, the temporally-entangled diffusion model, its training and sampling.

`load_model` and `TediModel` are imported on first use, so that `tedi_core.portable` (numpy and
ONNX Runtime only, for engines and machines without torch) imports without torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from tedi_core.model.checkpoint import TediModel, load_model

__version__ = "0.1.0"
__all__ = ["TediModel", "__version__", "load_model"]


def __getattr__(name: str) -> Any:
    if name in ("TediModel", "load_model"):
        from tedi_core.model import checkpoint

        return getattr(checkpoint, name)
    raise AttributeError(f"module 'tedi_core' has no attribute {name!r}")
