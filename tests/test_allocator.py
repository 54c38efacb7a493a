"""Freed tensor memory kept for reuse through a solve: page faults counted by the kernel.

Each case runs in a fresh interpreter: how soon the heap settles depends on what the process
allocated before, and a test process has allocated a great deal."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from mascot_mj.plan import allocator

pytestmark = pytest.mark.skipif(allocator._LIBC is None, reason="glibc's malloc only")

#: Larger than glibc's largest mmap threshold (32 MB), as show-10000's tensors are.
BLOCK_BYTES = 64 * 2**20
#: Rounds inside a block before its faults are counted: the heap grows to the rounds' working
#: set within a few.
SETTLING_ROUNDS = 8

ROUNDS = f"""
import json, resource, sys, torch
from mascot_mj.plan.allocator import reused_heap

def page_faults(repeats=4):
    # Minor page faults of evaluation-like rounds: three blocks allocated and filled by tensor
    # operations, then freed.
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(repeats):
        x = torch.ones({BLOCK_BYTES // 8}, dtype=torch.float64)
        y = x * 2.0
        z = (x + y).exp()
        del x, y, z
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before

faults = {{"outside": page_faults()}}
first = reused_heap()
first.__enter__()
page_faults({SETTLING_ROUNDS})
if sys.argv[1] == "nested":
    with reused_heap():
        pass
if sys.argv[1] == "overlapping":  # a block opened later and closed later: another thread's
    later = reused_heap()
    later.__enter__()
    first.__exit__(None, None, None)
    faults["inside"] = page_faults()
    later.__exit__(None, None, None)
else:
    faults["inside"] = page_faults()
    first.__exit__(None, None, None)
faults["after"] = page_faults()
print(json.dumps(faults))
"""


def _faults(case: str) -> dict:
    result = subprocess.run([sys.executable, "-c", ROUNDS, case], capture_output=True,
                            text=True, check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return json.loads(result.stdout)


def test_freed_blocks_are_reused_inside_and_returned_after():
    faults = _faults("flat")
    # Outside, each round maps fresh blocks and faults their pages in (fewer with transparent
    # huge pages).
    assert faults["outside"] >= 4 * 3 * BLOCK_BYTES // (2 * 2**20)
    assert faults["inside"] < faults["outside"] / 10
    assert faults["after"] > faults["outside"] / 4


def test_an_inner_block_leaves_the_outer_one_in_force():
    faults = _faults("nested")
    assert faults["inside"] < faults["after"] / 10


def test_the_settings_hold_until_the_last_open_block_closes():
    """A block that opened later and closes later (a solve in another thread) keeps them after
    the first one closes."""
    faults = _faults("overlapping")
    assert faults["inside"] < faults["after"] / 10
