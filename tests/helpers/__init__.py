"""Helpers shared by more than one test module, one module per concept.

Nothing here is collected: no file or function is named test_*. Test modules and conftest files
import from here, never from one another; a helper that serves one test module stays in it.
"""
