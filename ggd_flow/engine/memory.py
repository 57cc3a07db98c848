"""The allocator setting a step runs under: freed memory is kept for the next frame (glibc only).

Stages allocate and free the same few-MB tensors every frame. glibc's defaults serve allocations above
128 KiB with fresh ``mmap`` pages and give freed memory back to the kernel, which zero-fills the pages
again on the next touch, so much of a step's time goes to page faults in the kernel. Measured on the
2-core development machine (``docs/performance.md``): the masks stage of one 120-frame toy sequence on one
thread spent 7 of 28 s in the kernel and took 24 s; with the settings below it spends about 1 s there and
takes 18 s (map: 169 -> 137 s). dask's nanny makes it worse: it starts workers with
``MALLOC_TRIM_THRESHOLD_=65536`` (35 s for the same step), which the same call overrides.

The cost is that a process keeps up to :data:`TRIM_BYTES` of freed heap instead of returning it, which
does not raise the peak (the high-water mark is the same). Set ``GGD_FLOW_SYSTEM_MALLOC=1`` to leave the
allocator as it is.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

MMAP_THRESHOLD_BYTES = 32 << 20
"""Allocations below this come from the heap, where freed blocks are reused (glibc's maximum on 64 bits)."""
TRIM_BYTES = 512 << 20
"""Free memory at the top of the heap kept before any is returned to the kernel."""
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt's parameter numbers (malloc.h)
_applied: bool | None = None


def keep_freed_memory() -> bool:
    """Apply the allocator setting once per process; True when it is in force (glibc, not opted out)."""
    global _applied
    if _applied is None:
        _applied = False
        if sys.platform.startswith("linux") and os.environ.get("GGD_FLOW_SYSTEM_MALLOC", "") in ("", "0"):
            try:
                libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
                mallopt = libc.mallopt
            except (OSError, AttributeError):  # not glibc (musl has no mallopt): nothing to set
                return False
            _applied = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_BYTES))
    return _applied
