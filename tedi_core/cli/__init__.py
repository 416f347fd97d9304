"""Command-line entry points of tedi_core."""
