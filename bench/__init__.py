"""Research scripts that write the docs figures; their library code is tedi_core/evaluation/."""
