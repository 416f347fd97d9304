"""Sampling: the rolling buffer of streams (TEDi's sampler), inpainting of guides and
trajectories into it, the foot lock at output, and offline generation."""
