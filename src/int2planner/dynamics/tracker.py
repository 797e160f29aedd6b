"""Trajectory tracking: a decoupled LQR tracker (nuPlan-style) on a fitted reference.

The tracker never differentiates a plan's raw points: :func:`fit_reference` turns the poses into
smooth position, speed, acceleration, heading and curvature profiles first (regularised least
squares with jerk and curvature-rate penalties), so centimetre jitter in positions or headings
neither speeds the ego up nor steers it. Then, as in nuPlan's ``LQRTracker``:

- longitudinal: the reference's acceleration (feed-forward) plus an infinite-horizon discrete LQR
  on the progress and speed errors (a double integrator, weights ``q_progress``, ``q_speed``,
  ``r_accel``); exact on constant-speed and constant-acceleration references. A reference whose
  mean speed over the horizon is below ``stopping_speed`` is a stop (nuPlan has a stopping
  controller too): the ego is held at the plan's mean position;
- lateral: a discrete finite-horizon LQR on (lateral error, heading error, steering angle minus
  the curvature feed-forward angle) with the steering rate as input, its gains tabulated over speed.

Shapes: ``B`` vehicles; states (B, 5) :class:`EgoStateIndex`; references (B, T, 3) poses x, y [m],
heading [rad] at 0.1 s, 0.2 s, ... from the present.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from int2planner.dynamics.reference import ReferenceFitConfig, ReferenceProfile, fit_reference
from int2planner.dynamics.vehicle import (
    DT_S,
    NUM_EGO_STATE,
    EgoStateIndex,
    KinematicBicycle,
    VehicleParams,
    check_state,
)
from int2planner.geometry import wrap_angle


@dataclass(frozen=True)
class _Projection:
    """The ego's projection onto (B,) reference paths."""

    lateral_error: np.ndarray  # (B,) [m], positive = ego left of the path
    heading_error: np.ndarray  # (B,) [rad]
    along: np.ndarray  # (B,) [m] progress of the ego's foot point, 0 at reference row 0
    curvature: np.ndarray  # (B,) [1/m] at the preview point


def _check_reference(reference: np.ndarray, batch: int) -> None:
    if reference.ndim != 3 or reference.shape[0] != batch or reference.shape[2] != 3:
        raise ValueError(f"reference: shape {reference.shape}, expected ({batch}, T, 3)")
    if reference.shape[1] < 2:
        raise ValueError(f"reference: {reference.shape[1]} poses, expected at least 2")


class LQRTracker:
    """Decoupled LQR trajectory tracker on a fitted reference (see the module docstring).

    Lateral defaults follow nuPlan's tracker (weights 1 / 10 / 0, input weight 1).
    ``tracking_horizon`` is the number of reference poses one call looks at.
    """

    def __init__(
        self,
        params: VehicleParams | None = None,
        tracking_horizon: int = 10,
        q_speed: float = 2.0,
        q_progress: float = 1.0,
        r_accel: float = 1.0,
        q_lateral: tuple[float, float, float] = (1.0, 10.0, 0.0),
        r_steer_rate: float = 1.0,
        lateral_horizon: int = 20,
        curvature_preview_steps: int = 2,
        stopping_speed: float = 0.3,
        fit: ReferenceFitConfig | None = None,
        dt: float = DT_S,
    ):
        if tracking_horizon < 1 or lateral_horizon < 1:
            raise ValueError(
                f"tracking_horizon {tracking_horizon}, lateral_horizon {lateral_horizon}: must be >= 1"
            )
        self.params = params or VehicleParams()
        self.tracking_horizon = tracking_horizon
        self.q_speed, self.q_progress, self.r_accel = q_speed, q_progress, r_accel
        self.q_lateral = np.diag(np.asarray(q_lateral, float))
        self.r_steer_rate = r_steer_rate
        self.lateral_horizon = lateral_horizon
        self.curvature_preview_steps = curvature_preview_steps
        self.stopping_speed = stopping_speed
        self.fit = fit or ReferenceFitConfig()
        self.dt = dt

    @property
    def window(self) -> int:
        """Reference rows one control step reads."""
        return max(self.tracking_horizon, self.curvature_preview_steps + 2, 2)

    @cached_property
    def _longitudinal_gains(self) -> np.ndarray:
        """(2,) gains on (progress error, speed error) of the discrete double-integrator LQR."""
        dt = self.dt
        a = np.array([[1.0, dt], [0.0, 1.0]])
        b = np.array([[0.5 * dt * dt], [dt]])
        q = np.diag([self.q_progress, self.q_speed])
        p = q.copy()
        k = np.zeros((1, 2))
        for _ in range(2000):
            k = (b.T @ p @ a) / (self.r_accel + b.T @ p @ b)
            p_next = q + a.T @ p @ a - a.T @ p @ b @ k
            if np.allclose(p_next, p, rtol=1e-12, atol=1e-12):
                break
            p = p_next
        return k[0]

    # -- lateral gains, tabulated over speed ------------------------------------------------
    _SPEED_GRID = np.linspace(0.0, 40.0, 161)

    @cached_property
    def _lateral_gains(self) -> np.ndarray:
        """(V, 3) first-step gains of the finite-horizon LQR for each speed of ``_SPEED_GRID``."""
        dt, wb = self.dt, self.params.wheel_base_m
        v = np.maximum(self._SPEED_GRID, 0.2)
        n = len(v)
        a = np.tile(np.eye(3), (n, 1, 1))
        a[:, 0, 1] = v * dt
        a[:, 1, 2] = v * dt / wb
        bvec = np.zeros((n, 3, 1))
        bvec[:, 2, 0] = dt
        q, r = self.q_lateral, self.r_steer_rate
        p = np.tile(q, (n, 1, 1))
        k = np.zeros((n, 1, 3))
        at = a.transpose(0, 2, 1)
        bt = bvec.transpose(0, 2, 1)
        for _ in range(self.lateral_horizon):
            s = r + bt @ p @ bvec  # (n, 1, 1)
            k = (bt @ p @ a) / s  # (n, 1, 3)
            p = q + at @ p @ a - at @ p @ bvec @ k
        return k[:, 0, :]

    def _gains(self, speed: np.ndarray) -> np.ndarray:
        """(B, 3) lateral gains at speeds (B,) [m/s] (linear interpolation in the table)."""
        g = self._lateral_gains
        grid = self._SPEED_GRID
        return np.stack([np.interp(speed, grid, g[:, j]) for j in range(3)], axis=1)

    # -- geometry ------------------------------------------------------------------------------
    def _project(self, state: np.ndarray, ref: ReferenceProfile) -> _Projection:
        b, t = ref.heading.shape
        xy, h = ref.xy, ref.heading
        # a virtual point one step behind row 0 lets the ego sit behind the reference's start
        q = np.concatenate([2 * xy[:, :1] - xy[:, 1:2], xy], axis=1)  # (B, T + 1, 2)
        qh = np.concatenate([2 * h[:, :1] - h[:, 1:2], h], axis=1)  # (B, T + 1)
        qs = np.concatenate([2 * ref.progress[:, :1] - ref.progress[:, 1:2], ref.progress], axis=1)
        seg = np.diff(q, axis=1)  # (B, T, 2)
        seg_len = np.linalg.norm(seg, axis=-1)  # (B, T)
        short = seg_len < 1e-6
        head_dir = np.stack([np.cos(qh[:, :-1]), np.sin(qh[:, :-1])], axis=-1)
        tangent = np.where(short[..., None], head_dir, seg / np.maximum(seg_len, 1e-9)[..., None])
        rel = state[:, None, :2] - q[:, :-1]  # (B, T, 2)
        along = np.einsum("btk,btk->bt", rel, tangent)
        u = np.where(short, 0.0, along / np.maximum(seg_len, 1e-9))
        u_clip = np.clip(u, 0.0, 1.0)
        u_clip[:, 0] = np.minimum(u[:, 0], 1.0)  # extend the first segment backwards
        foot = q[:, :-1] + u_clip[..., None] * seg
        dist = np.linalg.norm(state[:, None, :2] - foot, axis=-1)
        j = np.argmin(dist, axis=1)  # (B,)
        r = np.arange(b)
        tan_j = tangent[r, j]
        d = state[:, :2] - foot[r, j]
        lateral = tan_j[:, 0] * d[:, 1] - tan_j[:, 1] * d[:, 0]
        uj = u_clip[r, j]
        h_ref = qh[r, j] + np.clip(uj, 0.0, 1.0) * (qh[r, j + 1] - qh[r, j])
        heading_err = wrap_angle(state[:, 2] - h_ref)
        s_ego = qs[r, j] + uj * (qs[r, j + 1] - qs[r, j])
        k_idx = np.minimum(np.maximum(j - 1, 0) + self.curvature_preview_steps, t - 1)
        lo = np.minimum(np.maximum(j - 1, 0), t - 1)
        curv = 0.5 * (ref.curvature[r, lo] + ref.curvature[r, k_idx])
        return _Projection(lateral, heading_err, s_ego, curv)

    def control(self, state: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Acceleration (B,) [m/s^2] and steering rate (B,) [rad/s] that track ``reference``
        (B, T >= 2, 3); the whole reference is fitted, its first :attr:`window` rows are tracked.
        The outputs are not yet clipped to the vehicle's limits (:class:`KinematicBicycle` does)."""
        check_state(state)
        _check_reference(reference, state.shape[0])
        profile = fit_reference(reference, self.fit)
        return self.control_profile(state, profile.window(0, self.window))

    def control_profile(self, state: np.ndarray, ref: ReferenceProfile) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`control`, on an already fitted reference (rows from 0.1 s after the present)."""
        check_state(state)
        proj = self._project(state, ref)
        v = state[:, EgoStateIndex.SPEED]
        dt = self.dt
        # the reference now (0.1 s before row 0), from row 0 of the smoothed profile
        a_ref = ref.accel[:, 0]
        v_now = ref.speed[:, 0] - a_ref * dt
        s_now = -(ref.speed[:, 0] * dt - 0.5 * a_ref * dt * dt)
        k_s, k_v = self._longitudinal_gains
        accel = a_ref - k_s * (proj.along - s_now) - k_v * (v - np.maximum(v_now, 0.0))
        # a plan that stands (mean speed over the horizon below ``stopping_speed``) is a stop: the
        # LQR holds the ego at the plan's mean position with zero speed, so the plan's jitter
        # neither creeps the ego forwards nor rolls it past the stop
        stopping = (np.mean(ref.speed, axis=1) < self.stopping_speed) & (v < self.stopping_speed + 0.5)
        hold = -k_s * (proj.along - np.mean(ref.progress, axis=1)) - k_v * v
        accel = np.where(stopping, hold, accel)
        # lateral: LQR on (e, psi, steer - feed-forward)
        steer_ff = np.arctan(self.params.wheel_base_m * proj.curvature)
        z = np.stack(
            [proj.lateral_error, proj.heading_error, state[:, EgoStateIndex.STEER] - steer_ff], axis=1
        )
        steer_rate = -np.einsum("bk,bk->b", self._gains(v), z)
        return accel, steer_rate


def _pad_reference(reference: np.ndarray, extra: int) -> np.ndarray:
    """(B, T + extra, 3) the reference extended past its end along its last step (constant velocity)."""
    if extra <= 0:
        return reference
    last = reference[:, -1]
    step = reference[:, -1, :2] - reference[:, -2, :2]
    k = np.arange(1, extra + 1)[None, :, None]
    ext = np.empty((reference.shape[0], extra, 3))
    ext[..., :2] = last[:, None, :2] + k * step[:, None, :]
    ext[..., 2] = last[:, None, 2]
    return np.concatenate([reference, ext], axis=1)


def track(
    state0: np.ndarray,
    reference: np.ndarray,
    steps: int,
    params: VehicleParams | None = None,
    tracker: LQRTracker | None = None,
    accel0: np.ndarray | None = None,
) -> np.ndarray:
    """(B, steps, 5) states at 0.1 s, 0.2 s, ... of vehicles starting at ``state0`` (B, 5) that
    track ``reference`` (B, T, 3) poses (at 0.1 s, 0.2 s, ... from the start) with the LQR tracker
    and the kinematic bicycle. The reference is fitted once; past its end it is extended at its
    final velocity. ``accel0`` (B,) is the acceleration before the start (for the jerk limit;
    default unlimited at the first step)."""
    check_state(state0)
    _check_reference(reference, state0.shape[0])
    tracker = tracker or LQRTracker(params)
    model = KinematicBicycle(params or tracker.params)
    horizon = tracker.window
    profile = fit_reference(_pad_reference(reference, steps + horizon - reference.shape[1]), tracker.fit)
    out = np.empty((state0.shape[0], steps, NUM_EGO_STATE))
    state = state0.astype(np.float64)
    prev = None if accel0 is None else np.asarray(accel0, float)
    for k in range(steps):
        accel, steer_rate = tracker.control_profile(state, profile.window(k, horizon))
        applied = model.limit_accel(accel, prev, tracker.dt)
        state = model.step(state, applied, steer_rate, tracker.dt)
        prev = applied
        out[:, k] = state
    return out


__all__ = ["LQRTracker", "track"]
