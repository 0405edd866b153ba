"""The exceptions gs2m raises, one class per kind of failure.

Every message names the cause (the file, the argument, the size asked for) and how to fix it.
The native module raises these classes too (``crates/gs2m-py/src/errors.rs`` maps each core error
variant to one of them by name), so users catch by type whichever layer failed.
"""

from __future__ import annotations

__all__ = [
    "InputError",
    "SfmError",
    "AdapterError",
    "GpuMemoryError",
    "DeviceLostError",
    "GpuError",
    "MissingDependencyError",
]


class InputError(ValueError):
    """Bad user input: a missing file, an unknown layout, an invalid matrix or array shape."""


class SfmError(InputError):
    """Structure from motion could not register enough images."""


class AdapterError(RuntimeError):
    """No usable GPU adapter (the message lists what was tried and how to get the CPU fallback)."""


class GpuMemoryError(MemoryError):
    """An allocation exceeded what the device allows (the message names the size and the limit)."""


class DeviceLostError(RuntimeError):
    """The GPU device was lost (driver reset or hang); outputs written so far are intact."""


class GpuError(RuntimeError):
    """A shader or validation failure inside gs2m: a bug, please report it."""


class MissingDependencyError(ImportError):
    """An optional dependency is not installed (the message names the ``pip install`` that adds it)."""
