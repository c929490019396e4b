"""Giving the heap memory a long capture run frees back to the OS."""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
from collections.abc import Callable


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    """glibc's ``malloc_trim`` (None elsewhere)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        trim: Callable[[int], int] = libc.malloc_trim
    except (OSError, AttributeError):
        return None
    return trim


def release_free_memory() -> None:
    """Give memory that is free inside the C heap back to the OS.

    Every capture allocates and frees a few MB of differently sized buffers (frames,
    clouds, encoded messages); glibc keeps freed memory in the heap, so the resident size
    of a long run creeps up by several MB per 1,000 captures although nothing leaks.
    ``malloc_trim(0)`` (a few milliseconds) returns it; called every ``trim_every``
    captures it keeps the daemon's memory flat over hours.
    """
    trim = _malloc_trim()
    if trim is not None:
        trim(0)
