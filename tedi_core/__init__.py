"""TEDi core: motion data, the temporally-entangled diffusion model, its training and sampling."""

from __future__ import annotations

__version__ = "0.1.0"
