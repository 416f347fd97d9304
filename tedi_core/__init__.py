"""TEDi core: motion data, the temporally-entangled diffusion model, its training and sampling."""

from __future__ import annotations

from tedi_core.model.checkpoint import TediModel, load_model

__version__ = "0.1.0"
__all__ = ["TediModel", "__version__", "load_model"]
