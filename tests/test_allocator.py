"""Freed tensor memory kept for reuse through a solve: page faults counted by the kernel."""

from __future__ import annotations

import resource

import pytest
import torch

from mascot_mj.plan import allocator
from mascot_mj.plan.allocator import reused_heap

pytestmark = pytest.mark.skipif(allocator._LIBC is None, reason="glibc's malloc only")

#: Larger than glibc's largest mmap threshold (32 MB), as show-10000's tensors are.
BLOCK_BYTES = 64 * 2**20


def _page_faults(repeats: int = 4) -> int:
    """Minor page faults of ``repeats`` evaluation-like rounds: three blocks allocated and
    filled by tensor operations, then freed."""
    count = BLOCK_BYTES // 8
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(repeats):
        x = torch.ones(count, dtype=torch.float64)
        y = x * 2.0
        z = (x + y).exp()
        del x, y, z
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


def test_freed_blocks_are_reused_inside_and_returned_after():
    outside = _page_faults()
    # Outside, each round maps fresh blocks and faults their pages in (fewer with transparent
    # huge pages).
    assert outside >= 4 * 3 * BLOCK_BYTES // (2 * 2**20)
    with reused_heap():
        _page_faults()  # the heap grows to the rounds' working set
        inside = _page_faults()
    after = _page_faults()
    assert inside < outside / 10
    assert after > outside / 4


def test_an_inner_block_leaves_the_outer_one_in_force():
    with reused_heap():
        _page_faults()
        with reused_heap():
            pass
        inside = _page_faults()
    assert inside < _page_faults() / 10
