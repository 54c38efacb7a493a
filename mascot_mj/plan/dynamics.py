"""Double-integrator dynamics, discretised exactly as MuJoCo steps them.

One control step of length ``dt`` holds the control over ``k`` simulator substeps of
``h = dt / k``. MuJoCo's Euler integrator is semi-implicit (``v += h a; x += h v``); composing k
such substeps gives, exactly::

    v' = v + dt u,    x' = x + dt v + c u,    c = h^2 k (k + 1) / 2,

and the paper's forward Euler (``x += h v_old``) gives the same form with c = h^2 k (k - 1) / 2.
The rollout below is therefore two cumulative sums over time: batched, differentiable, and
equal to a substep loop up to rounding.
"""

from __future__ import annotations

import torch

from mascot_mj.scenario.schema import SCHEMA

INTEGRATORS = SCHEMA["horizon"]["integrator"].choices


def position_gain(*, dt: float, substeps: int, integrator: str) -> float:
    """Coefficient ``c`` of the control in one control step's position update."""
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    h = dt / substeps
    extra = 1 if integrator == "semi-implicit" else -1
    return h * h * substeps * (substeps + extra) / 2


def rollout(positions: torch.Tensor, velocities: torch.Tensor, controls: torch.Tensor, *,
            dt: float, substeps: int = 1, integrator: str = "semi-implicit"
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """States of the agents under piecewise-constant accelerations.

    Parameters
    ----------
    positions, velocities : torch.Tensor
        Initial state, shape (..., N, d) (leading batch dimensions broadcast with ``controls``).
    controls : torch.Tensor
        Accelerations, shape (..., S, N, d).
    dt : float
        Control step, s.
    substeps : int
        Simulator substeps per control step.
    integrator : str
        ``"semi-implicit"`` (MuJoCo's Euler) or ``"forward-euler"`` (the paper's).

    Returns
    -------
    positions, velocities : torch.Tensor
        Shape (..., S + 1, N, d); index 0 is the initial state.
    """
    if controls.dim() < 3:
        raise ValueError(f"controls must have shape (..., S, N, d), got {tuple(controls.shape)}")
    gain = position_gain(dt=dt, substeps=substeps, integrator=integrator)
    x0 = positions.unsqueeze(-3)
    v0 = velocities.unsqueeze(-3)
    v = torch.cat([v0.expand_as(controls[..., :1, :, :]),
                   v0 + dt * torch.cumsum(controls, dim=-3)], dim=-3)
    increments = dt * v[..., :-1, :, :] + gain * controls
    x = torch.cat([x0.expand_as(controls[..., :1, :, :]),
                   x0 + torch.cumsum(increments, dim=-3)], dim=-3)
    return x, v
