"""Exception types for bad user input.

Plain Python classes for now; the compiled core may later re-export them.
Every raise site writes a message that names the offending file (or value),
what is wrong with it, and how to fix it.
"""

from __future__ import annotations

__all__ = ["InputError", "SfmError"]


class InputError(ValueError):
    """Bad user input: a missing file, an unknown layout, an invalid matrix, …"""


class SfmError(InputError):
    """Structure from motion could not register enough images."""
