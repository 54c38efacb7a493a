"""Will a problem fit in memory? Estimated from its sizes before anything large is allocated.

:func:`peak_bytes` sums how the optimiser's and the replay's memory grow with the problem
(agents N, reference points M, control steps S, substeps, dimension d, dtype and which cost
terms are on; each term adds its own part,
:meth:`~mascot_mj.plan.terms.CostTerm.memory_bytes`); change it with the code it describes.
The loader refuses a scenario whose estimate exceeds the memory of the machine (or of its
cgroup, or the GPU's for a CUDA device), naming the estimate, the limit and the largest
contributor, so a run that would be killed part-way is refused up front.

The estimate counts the arrays that are alive together at the peak of one optimiser iteration,
with the temporaries of each step, rounded up (``benchmarks/bench_memory.py`` sets it against
the measured peak of optimise and replay):

* controls, states and their gradients, ~16 arrays of (S, N, d), plus the optimiser's state
  (Adam 2, L-BFGS 2 x history_size + 4 arrays);
* the terminal match: an (N, M) cost matrix and plan (float64 for the solver) and their tensors,
  for the largest keyframe of a show (keyframes are matched in blocks of at most 4 MiB, one
  problem at a time beyond it);
* the running match when costed, and the per-step assignment the pipeline writes (the running
  or, without it, the terminal shape at every state): (S + 1, N, M) of the same; a show's
  assignment comes from its keyframes' matches, one at a time;
* each costed term's own arrays, as the term states them (congestion: the (S, N, N) Gaussian
  kernel and the temporaries building it; obstacle penalties: (S, N, K) distances and theirs);
* the replay: MuJoCo rollout states for every substep of one chunk of at most
  :data:`REPLAY_CHUNK_BYTES`, and the states at every control instant;
* a fixed allowance for the interpreter and its libraries.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import torch

#: The interpreter with torch, scipy, POT and MuJoCo imported, bytes, rounded up.
BASELINE_BYTES = 512 * 2 ** 20
#: Largest block of substep states a replay rolls out at once (bytes): a show's every substep
#: of thousands of agents would not fit in memory (``mascot_mj.physics.simulate.replay``).
REPLAY_CHUNK_BYTES = 256 * 2 ** 20
#: cgroup v2 memory limit of the current process's group (absent outside containers).
CGROUP_LIMIT = Path("/sys/fs/cgroup/memory.max")


@dataclass(frozen=True)
class ProblemSize:
    """What the memory of a run depends on.

    ``agents`` N; ``terminal_points`` and ``running_points`` M (running: 0 when not costed);
    ``steps`` S and ``substeps``; ``dimension`` d; ``dtype_bytes`` (8 for float64, 4 for
    float32); ``obstacles`` K modelled ones; ``method`` and ``history_size`` of the optimiser;
    ``keyframe_points`` the most points of one of a show's keyframes before the last (the
    terminal shape); ``show`` whether the problem has keyframes; ``costed`` the names of the
    cost terms that are costed (each adds its own memory).
    """

    agents: int
    terminal_points: int
    running_points: int
    steps: int
    substeps: int
    dimension: int
    dtype_bytes: int
    obstacles: int
    method: str
    history_size: int
    keyframe_points: int = 0
    show: bool = False
    costed: tuple[str, ...] = ()


def peak_bytes(size: ProblemSize) -> dict[str, int]:
    """Estimated bytes of each contributor at the peak of a run; ``"total"`` sums them.

    Parameters
    ----------
    size : ProblemSize
        The problem's dimensions.

    Returns
    -------
    dict
        ``controls``, ``terminal``, ``running``, ``assignment``, ``replay``, ``baseline``, one
        entry per costed term that needs memory of its own (``congestion``, ``obstacle``, ...:
        :meth:`mascot_mj.plan.terms.CostTerm.memory_bytes`) and ``total``, in bytes (Python
        ints: no overflow at any size).
    """
    from mascot_mj.plan.terms import COST_TERMS  # the terms know their own memory

    n, s, d, b = size.agents, size.steps, size.dimension, size.dtype_bytes
    optimiser_state = {"adam": 2, "lbfgs": 2 * size.history_size + 4}.get(size.method, 0)
    # A matching keeps costs and plans in float64 for the solver, plus the tensors of both.
    match_bytes = 16 + 2 * b
    matched = size.running_points or size.terminal_points
    # Per substep, float64: rollout's states (time, qpos, qvel) and their concatenated copy,
    # the repeated controls, and the positions the separation is measured on.
    substep_bytes = (7 * n * d + 2) * 8
    chunk_substeps = max(size.substeps, REPLAY_CHUNK_BYTES // ((2 * n * d + 1) * 8)
                         // size.substeps * size.substeps)
    parts = {
        "controls": (16 + optimiser_state) * s * n * d * b,
        "terminal": n * max(size.terminal_points, size.keyframe_points) * (match_bytes + 8),
        "running": s * n * size.running_points * match_bytes,
        "assignment": 0 if size.show and not size.running_points else (
            (s + 1) * n * matched * match_bytes),
        # One chunk of substep states, and the states at the control instants (time, qpos,
        # qvel and the positions and velocities taken from them).
        "replay": (min(s * size.substeps, chunk_substeps) + 1) * substep_bytes
        + (s + 1) * (5 * n * d + 1) * 8,
        "baseline": BASELINE_BYTES,
    }
    for name in size.costed:
        extra = COST_TERMS[name].memory_bytes(size)
        if extra:
            parts[name] = extra
    parts["total"] = sum(parts.values())
    return parts


def available_bytes(device: str = "cpu") -> int | None:
    """Memory a run can use at most: the GPU's for a CUDA device, else the machine's physical
    memory or its cgroup limit, whichever is smaller; None where it cannot be told."""
    if device.startswith("cuda"):
        return int(torch.cuda.get_device_properties(torch.device(device)).total_memory)
    limits = []
    try:
        limits.append(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        pass
    try:
        text = CGROUP_LIMIT.read_text().strip()
        if text.isdigit():
            limits.append(int(text))
    except OSError:
        pass
    return min(limits) if limits else None


def describe(count: float) -> str:
    """Bytes as a short human figure: ``"6.8 GB"``."""
    for unit, factor in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if count >= factor:
            return f"{count / factor:.3g} {unit}"
    return f"{count / 1e3:.3g} kB"
