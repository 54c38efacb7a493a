"""Freed tensor memory kept for reuse through a solve (glibc's malloc).

glibc serves an allocation above its mmap threshold (at most 32 MB on 64-bit systems) with a
fresh ``mmap`` and unmaps it on free. An evaluation allocates its (S, N, d) temporaries anew,
so at show scale (``show-10000``: 81 MB each) every evaluation faults its memory in page by
page, zero-filled by the kernel: about half of an evaluation's time in ``show-10000`` went to
the kernel (``benchmarks/bench_scale.py``'s allocator table measures it). Inside
:func:`reused_heap` such blocks come from the heap instead, which is not trimmed, so a block
freed by one evaluation is reused by the next; on exit glibc's defaults return and the heap is
trimmed. Elsewhere (macOS, musl) it does nothing.

>>> with reused_heap():
...     pass
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util

#: ``mallopt`` parameters and glibc's defaults (mallopt(3)).
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_MAX = -1, -2, -4
DEFAULTS = {M_MMAP_MAX: 65536, M_TRIM_THRESHOLD: 128 * 1024, M_TOP_PAD: 128 * 1024}
#: Inside :func:`reused_heap`: no mmap; free memory at the heap's top kept up to the largest
#: value ``mallopt`` takes; and each growth of the heap reserves 1 GB more (address space,
#: not memory, until touched), so the small objects Python allocates between two evaluations
#: do not split the freed block at the top and push the next large one onto fresh pages.
REUSE = {M_MMAP_MAX: 0, M_TRIM_THRESHOLD: 2**31 - 1, M_TOP_PAD: 2**30}


def _glibc():
    """The C library when it is glibc (it has ``malloc_trim``), else None."""
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        library = ctypes.CDLL(name)
    except OSError:
        return None
    return library if hasattr(library, "mallopt") and hasattr(library, "malloc_trim") else None


_LIBC = _glibc()
_depth = 0  # blocks entered and not left: only the outermost one sets and restores


@contextlib.contextmanager
def reused_heap():
    """Within the block, large allocations come from the heap and freed ones stay there for
    reuse (no ``mmap``, no trimming); after it, glibc's defaults and a trimmed heap. Blocks
    nest (a solve inside a tracked run)."""
    global _depth
    outermost = _depth == 0 and _LIBC is not None
    if outermost:
        for parameter, value in REUSE.items():
            _LIBC.mallopt(parameter, value)
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        if outermost:
            for parameter, value in DEFAULTS.items():
                _LIBC.mallopt(parameter, value)
            _LIBC.malloc_trim(0)
