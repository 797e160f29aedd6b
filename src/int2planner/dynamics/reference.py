"""A plan's poses -> smooth speed, acceleration, heading and curvature profiles (regularised fits).

A tracker that differentiates a plan's raw points turns their jitter into speed and steering:
summed point-to-point distances of a learned plan that moves 0.4 m in 1 s add up to 2.8 m, and
headings differenced over 0.1 s swing by degrees. As nuPlan's LQR tracker does
(``get_velocity_curvature_profiles_with_derivatives_from_poses``), the profiles here come from
regularised least-squares fits instead, each a linear solve:

1. positions: ``min sum |p_hat - p|^2 + snap_penalty * sum |d^4 p_hat / dt^4|^2`` (a Whittaker
   smoother with a snap penalty; polynomials up to constant jerk pass unchanged), continued one
   second before the plan's first row (no data there), so that row 0, which the tracker reads,
   is inside the fit: a jerk penalty, or derivatives taken at the fit's edge, read a plan that
   speeds up gently from 0.5 m/s as 0.08 m/s slower than it is and a -3 m/s^2 stop as
   -1.5 m/s^2 (docs/closed_loop.md §8);
2. headings: the direction of the smoothed path while the plan moves forwards (above
   ``path_heading_speed``; the plan's own headings when it stands or creeps), unwrapped and
   smoothed with ``heading_penalty * sum |d^2 h / dt^2|^2``;
3. speed: the smoothed displacement projected on the smoothed heading (signed, so jitter does not
   add up to speed), acceleration its derivative;
4. curvature: ``min sum (v dt kappa - dh)^2 + curvature_rate_penalty * sum (d kappa / dt)^2``
   (+ a small ridge), nuPlan's curvature fit, well posed at standstill.

Shapes: ``B`` references of ``T`` poses at 0.1 s, 0.2 s, ... after the present.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import solveh_banded

from int2planner.geometry import wrap_angle

DT_S = 0.1


@dataclass(frozen=True)
class ReferenceFitConfig:
    """Penalties of the fits (see the module docstring); larger is smoother. ``snap_penalty``
    [s^8] sets the positions' cut-off at ``snap_penalty^(-1/8)`` rad/s (0.38 Hz for 1e-3), so
    decimetres of 10 Hz jitter vanish while a 5 m/s^2 stop keeps its place within 0.3 m
    (tests/test_controller.py); ``heading_penalty`` [s^4] likewise for headings;
    ``curvature_rate_penalty`` [s^2 / m^2 ... relative to (v dt)^2] smooths curvature where the
    plan is slow."""

    snap_penalty: float = 1e-3
    heading_penalty: float = 2e-4
    curvature_rate_penalty: float = 1e-2
    curvature_ridge: float = 1e-4
    path_heading_speed: tuple[float, float] = (1.0, 3.0)  # [m/s] blend from plan to path headings
    dt: float = DT_S

    def __post_init__(self) -> None:
        for name in ("snap_penalty", "heading_penalty", "curvature_rate_penalty", "curvature_ridge"):
            if getattr(self, name) < 0:
                raise ValueError(f"ReferenceFitConfig.{name}: {getattr(self, name)}, must be >= 0")
        lo, hi = self.path_heading_speed
        if not 0 <= lo < hi:
            raise ValueError(
                f"ReferenceFitConfig.path_heading_speed: {self.path_heading_speed}, need 0 <= lo < hi"
            )
        if self.dt <= 0:
            raise ValueError(f"ReferenceFitConfig.dt: {self.dt}, must be > 0")


@dataclass(frozen=True)
class ReferenceProfile:
    """Smoothed references, (B, T) each unless said, at 0.1 s, 0.2 s, ... after the present.

    - ``xy``: (B, T, 2) smoothed positions [m]; ``heading`` [rad] (unwrapped);
    - ``speed`` [m/s] (signed: negative if the plan moves backwards), ``accel`` [m/s^2];
    - ``curvature`` [1/m]; ``progress`` [m]: signed distance along the path from row 0.
    """

    xy: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    curvature: np.ndarray
    progress: np.ndarray

    def window(self, start: int, length: int) -> ReferenceProfile:
        """Rows [start, start + length) with progress re-based at ``start``."""
        sl = slice(start, start + length)
        prog = self.progress[:, sl]
        return ReferenceProfile(
            xy=self.xy[:, sl],
            heading=self.heading[:, sl],
            speed=self.speed[:, sl],
            accel=self.accel[:, sl],
            curvature=self.curvature[:, sl],
            progress=prog - prog[:, :1],
        )


def _difference(n: int, order: int) -> np.ndarray:
    """(n - order, n) finite-difference matrix of ``order``."""
    d = np.eye(n)
    for _ in range(order):
        d = np.diff(d, axis=0)
    return d


LEAD_ROWS = 10  # rows of the position fit before row 0 (1 s, several times the fit's reach)


@lru_cache(maxsize=64)
def _padded_smoother(n: int, order: int, penalty: float, dt: float, lead: int) -> np.ndarray:
    """(lead + n, n) matrix of the Whittaker smoother over ``lead`` rows without data followed by
    ``n`` rows of data: ``min sum_data |x - y|^2 + penalty / dt^(2 order) |D x|^2``. On the lead
    rows the solution is the fit's polynomial continuation (degree ``order - 1``). Without
    smoothing (``penalty`` 0, or too few rows) the data pass unchanged and are continued by
    their own polynomial (a vanishing penalty, of order at most ``n``)."""
    k = min(order, n)
    lam = penalty / dt ** (2 * order) if penalty > 0 and n > order else 1e-6
    rows = lead + n
    d = _difference(rows, k)
    m = np.diag(np.concatenate([np.zeros(lead), np.ones(n)])) + lam * (d.T @ d)  # SPD, bandwidth k
    # a banded Cholesky solve: accurate for this ill-conditioned matrix (1e-7 m on polynomials) and
    # free of threaded BLAS reductions, so every process gets the same bits (one process, a pool
    # and Ray give identical results: tests/test_distributed.py)
    ab = np.zeros((k + 1, rows))
    for j in range(k + 1):
        ab[k - j, j:] = np.diagonal(m, j)
    out = solveh_banded(ab, np.eye(rows)[:, lead:])
    out.setflags(write=False)
    return out


@lru_cache(maxsize=64)
def _smoother(n: int, order: int, penalty: float, dt: float) -> np.ndarray:
    """(n, n) matrix of the Whittaker smoother ``(I + penalty / dt^(2 order) D'D)^-1``."""
    if n <= order or penalty == 0:
        return np.eye(n)
    d = _difference(n, order)
    m = np.eye(n) + (penalty / dt ** (2 * order)) * (d.T @ d)
    out = np.linalg.inv(m)
    out.setflags(write=False)
    return out


def fit_reference(poses: np.ndarray, config: ReferenceFitConfig | None = None) -> ReferenceProfile:
    """Fit the profiles of ``poses`` (B, T, 3): x, y [m], heading [rad] at 0.1 s steps (T >= 2)."""
    if poses.ndim != 3 or poses.shape[2] != 3 or poses.shape[1] < 2:
        raise ValueError(f"poses: shape {poses.shape}, expected (B, T >= 2, 3)")
    config = config or ReferenceFitConfig()
    b, t, _ = poses.shape
    dt = config.dt
    s_pos = _padded_smoother(t, 4, config.snap_penalty, dt, LEAD_ROWS)
    s_head = _smoother(t, 2, config.heading_penalty, dt)
    # the smoothed path LEAD_ROWS before row 0 too (no data there: the fit's own continuation),
    # so that row 0, which the tracker reads, is an interior row of the fit and its derivatives
    xy_lead = np.einsum("ts,bsk->btk", s_pos, poses[..., :2].astype(np.float64))  # (B, P + T, 2)
    xy = xy_lead[:, LEAD_ROWS:]
    given = np.unwrap(poses[..., 2].astype(np.float64), axis=1)
    vel_lead = np.gradient(xy_lead, dt, axis=1)
    vel = vel_lead[:, LEAD_ROWS:]  # (B, T, 2)
    acc = np.gradient(vel_lead, dt, axis=1)[:, LEAD_ROWS:]  # (B, T, 2)
    # moving forwards, the heading follows the smoothed path (a rear axle's heading is its direction
    # of motion); slower than ``path_heading_speed`` it blends into the plan's own headings
    forward = np.einsum("btk,btk->bt", vel, np.stack([np.cos(given), np.sin(given)], axis=-1))
    w = np.clip((forward - config.path_heading_speed[0]) / np.ptp(config.path_heading_speed), 0.0, 1.0)
    path_h = np.arctan2(vel[..., 1], vel[..., 0])
    heading = (given + w * wrap_angle(path_h - given)) @ s_head.T
    direction = np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    speed = np.einsum("btk,btk->bt", vel, direction)
    accel = np.einsum("btk,btk->bt", acc, direction)  # d speed / dt along the path
    # progress: trapezoid of the projected displacement (signed)
    step = np.einsum("btk,btk->bt", np.diff(xy, axis=1), 0.5 * (direction[:, 1:] + direction[:, :-1]))
    progress = np.concatenate([np.zeros((b, 1)), np.cumsum(step, axis=1)], axis=1)
    curvature = _fit_curvature(heading, speed, config)
    return ReferenceProfile(xy, heading, speed, accel, curvature, progress)


def _fit_curvature(heading: np.ndarray, speed: np.ndarray, config: ReferenceFitConfig) -> np.ndarray:
    """(B, T) curvature [1/m]: ``min |diag(v dt) k - dh|^2 + w |D k / dt|^2 + ridge |k|^2``."""
    t = heading.shape[1]
    dt = config.dt
    dh = np.diff(heading, axis=1)  # (B, T - 1), heading change from row k to k + 1
    v = 0.5 * (speed[:, 1:] + speed[:, :-1])  # (B, T - 1)
    # the curvature of step k applies between rows k and k + 1; row T - 1 repeats the last step
    a = v * dt  # (B, T - 1)
    d = _difference(t - 1, 1)
    reg = (config.curvature_rate_penalty / dt**2) * (d.T @ d) + config.curvature_ridge * np.eye(t - 1)
    lhs = reg[None] + np.einsum("bi,ij->bij", a * a, np.eye(t - 1))
    rhs = a * dh
    kappa = np.linalg.solve(lhs, rhs[..., None])[..., 0]
    return np.concatenate([kappa, kappa[:, -1:]], axis=1)


__all__ = ["ReferenceFitConfig", "ReferenceProfile", "fit_reference"]
