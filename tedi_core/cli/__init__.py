"""Command-line entry points of tedi_core."""

from __future__ import annotations

import argparse

from tedi_core import __version__


def add_version(parser: argparse.ArgumentParser) -> None:
    """`--version`: print `PROG VERSION` (tedi_core's version) and exit 0."""
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
