"""Giving freed memory back to the system in a long-running studio.

Each browser tab that connects and leaves makes the websocket layer allocate and free buffers
(tens of kilobytes per message bundle); glibc's allocator keeps most of what was freed in its
heap, so a studio whose tabs come and go all day grows in resident memory (measured: +45 MB
after 150 connections, back to +9 MB after `malloc_trim`). `release` asks the allocator to
return the free pages; the studio calls it when a tab leaves. Elsewhere than glibc it does
nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools


@functools.cache
def _trim():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return libc.malloc_trim
    except (OSError, AttributeError):  # not glibc (macOS, musl): nothing to ask
        return None


def release(*_) -> bool:
    """Return the allocator's free memory to the system; True where it could ask (glibc)."""
    trim = _trim()
    if trim is None:
        return False
    trim(0)
    return True
