"""Benchmarks of tedi_core: measurements importable on their own, driven by `tedi-bench`."""

from __future__ import annotations
