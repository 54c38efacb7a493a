"""Freed tensor memory kept for reuse through a solve (glibc's malloc).

glibc serves an allocation above its mmap threshold (at most 32 MB on 64-bit systems) with a
fresh ``mmap`` and unmaps it on free. An evaluation allocates its (S, N, d) temporaries anew,
so at show scale (``show-10000``: 81 MB each) every evaluation faults its memory in page by
page, zero-filled by the kernel: at N = 10 000 most of an evaluation's time went to the kernel
(the table "Freed memory reused" of ``benchmarks/bench_scale.py``). Inside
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
import threading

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
_open = 0  # blocks entered and not yet left, in any thread
_lock = threading.Lock()


def _apply(settings: dict[int, int]) -> None:
    for parameter, value in settings.items():
        _LIBC.mallopt(parameter, value)


@contextlib.contextmanager
def reused_heap():
    """Within the block, large allocations come from the heap and freed ones stay there for
    reuse (no ``mmap``, no trimming); after it, glibc's defaults and a trimmed heap. The
    settings are the process's: they hold while any block is open, nested or in another thread
    (solves of a sweep on a thread pool), and the last block to close restores them."""
    global _open
    if _LIBC is None:
        yield
        return
    with _lock:
        _open += 1
        if _open == 1:
            _apply(REUSE)
    try:
        yield
    finally:
        with _lock:
            _open -= 1
            if _open == 0:
                _apply(DEFAULTS)
                _LIBC.malloc_trim(0)
