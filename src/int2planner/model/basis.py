"""A smooth trajectory parameterisation: clamped cubic B-splines over the future horizon.

A head that regresses ``Tf`` x 2 points independently gives plans whose points jitter by
decimetres (0.13 m measured on the grid-trained model), and headings taken from differences of
such points are noise. With ``C`` control points per axis the trajectory is a cubic spline (C2
continuous, resolution ``horizon / (C - 3)``), its position at the present is 0 by construction
(the first control point is fixed at the origin) and its velocity comes analytically from the
same coefficients, so the planner hands the tracker the model's own headings.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.interpolate import BSpline

DEGREE = 3


@lru_cache(maxsize=8)
def bspline_basis(num_steps: int, num_control: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity bases, (Tf, C - 1) each, at t = dt, 2 dt, ... Tf dt [s].

    A trajectory is ``basis @ coeffs`` (coeffs (C - 1, 2)) and its velocity ``velocity @ coeffs``
    [units per s]; the dropped first control point pins the position at t = 0 to 0.
    """
    if num_control < DEGREE + 2:
        raise ValueError(f"trajectory_basis: {num_control} control points, expected >= {DEGREE + 2}")
    horizon = num_steps * dt
    interior = np.linspace(0.0, horizon, num_control - DEGREE + 1)[1:-1]
    knots = np.concatenate([np.zeros(DEGREE + 1), interior, np.full(DEGREE + 1, horizon)])
    t = np.arange(1, num_steps + 1) * dt
    pos = np.empty((num_steps, num_control))
    vel = np.empty((num_steps, num_control))
    for j in range(num_control):
        c = np.zeros(num_control)
        c[j] = 1.0
        spline = BSpline(knots, c, DEGREE, extrapolate=False)
        pos[:, j] = spline(t)
        vel[:, j] = spline.derivative()(t)
    pos[-1] = np.nan_to_num(pos[-1])  # the right end is inside the closed interval
    return pos[:, 1:].copy(), vel[:, 1:].copy()
