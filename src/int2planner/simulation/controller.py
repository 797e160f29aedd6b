"""Ego motion model and trajectory tracker: a kinematic bicycle and an LQR tracker (nuPlan-style).

Everything is vectorised over a batch ``B`` of independent vehicles (e.g. PDM-Closed's proposals).
State rows are (B, 5) with columns :class:`EgoStateIndex`: x, y [m], heading [rad], speed [m/s],
front-wheel steering angle [rad]. The reference point of the state is treated as the rear axle of
the bicycle (scenario boxes give the box centre; at the speeds and curvatures of urban driving the
difference is a few centimetres of lateral offset, which the tracker's feedback removes).

Tracking is decoupled, as in nuPlan's ``LQRTracker``:

- longitudinal: the reference's own acceleration (feed-forward, from a least-squares quadratic
  fit of its progress over the first ``fit_steps`` poses) plus an infinite-horizon discrete LQR
  on the progress and speed errors (a double integrator, weights ``q_progress``, ``q_speed``,
  ``r_accel``); exact on constant-speed and constant-acceleration references. The fit spans the
  whole tracking horizon (1 s), as nuPlan's velocity fit does: over 0.4 s, the jitter of a
  learned plan's points (a few decimetres) became accelerations of several m/s^2 (in
  ``test_replanned_jittery_reference_keeps_its_speed`` a replanned 10 m/s plan with +/- 0.25 m
  jitter reached 19 m/s within 3 s);
- lateral: a discrete finite-horizon LQR on (lateral error, heading error, steering angle minus
  the curvature feed-forward angle) with the steering rate as input, its gains tabulated over speed.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from functools import cached_property

import numpy as np

DT_S = 0.1


class EgoStateIndex(IntEnum):
    """Columns of a bicycle state row (units: m, m, rad, m/s, rad)."""

    X = 0
    Y = 1
    HEADING = 2
    SPEED = 3
    STEER = 4


NUM_EGO_STATE = len(EgoStateIndex)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class VehicleParams:
    """Geometry and actuation limits of the ego (a mid-size car; nuPlan's Pacifica has 3.09 m).

    Units: m, rad, rad/s, m/s^2, m/s^3, m/s.
    """

    wheel_base_m: float = 2.7
    max_steer_rad: float = 0.6
    max_steer_rate: float = 0.6
    max_accel: float = 3.0
    max_decel: float = -6.0
    max_jerk: float = 10.0
    max_speed: float = 40.0
    length_m: float = 4.5
    width_m: float = 1.9

    def __post_init__(self) -> None:
        for name in ("wheel_base_m", "max_steer_rad", "max_steer_rate", "max_accel", "max_jerk", "max_speed"):
            if getattr(self, name) <= 0:
                raise ValueError(f"VehicleParams.{name}: {getattr(self, name)}, must be > 0")
        if self.max_decel >= 0:
            raise ValueError(f"VehicleParams.max_decel: {self.max_decel}, must be < 0 (a deceleration)")
        if self.max_steer_rad >= np.pi / 2:
            raise ValueError(f"VehicleParams.max_steer_rad: {self.max_steer_rad}, must be < pi/2")


def _check_state(state: np.ndarray) -> None:
    if not isinstance(state, np.ndarray) or state.ndim != 2 or state.shape[1] != NUM_EGO_STATE:
        raise ValueError(f"state: shape {getattr(state, 'shape', None)}, expected (B, {NUM_EGO_STATE})")


def state_from_kinematics(
    x: np.ndarray,
    y: np.ndarray,
    heading: np.ndarray,
    speed: np.ndarray,
    yaw_rate: np.ndarray,
    params: VehicleParams = VehicleParams(),
) -> np.ndarray:
    """(B, 5) bicycle states from poses, speeds [m/s] and yaw rates [rad/s] (all (B,) or scalars);
    the steering angle is the one that explains the yaw rate, clipped to the limit."""
    x, y, heading, speed, yaw_rate = np.broadcast_arrays(
        *map(np.atleast_1d, (x, y, heading, speed, yaw_rate))
    )
    v = np.maximum(np.abs(speed), 0.5)
    steer = np.clip(
        np.arctan(params.wheel_base_m * yaw_rate / v), -params.max_steer_rad, params.max_steer_rad
    )
    steer = np.where(np.abs(speed) < 0.5, 0.0, steer)
    out = np.zeros((len(x), NUM_EGO_STATE))
    out[:, EgoStateIndex.X] = x
    out[:, EgoStateIndex.Y] = y
    out[:, EgoStateIndex.HEADING] = wrap_angle(heading)
    out[:, EgoStateIndex.SPEED] = np.clip(speed, 0.0, params.max_speed)
    out[:, EgoStateIndex.STEER] = steer
    return out


class KinematicBicycle:
    """Kinematic bicycle model with steering, steering-rate, acceleration, jerk and speed limits.

    Integration over one step ``dt``: the inputs are clipped to the limits, speed and steering
    angle advance linearly, and the pose is integrated with the midpoint speed and yaw rate (exact
    on a circle of constant speed and steering). Speed never goes below 0 (no reversing).
    """

    def __init__(self, params: VehicleParams = VehicleParams()):
        self.params = params

    def step(
        self,
        state: np.ndarray,
        accel: np.ndarray,
        steer_rate: np.ndarray,
        dt: float = DT_S,
        prev_accel: np.ndarray | None = None,
    ) -> np.ndarray:
        """Advance (B, 5) states by ``dt`` [s] under accelerations (B,) [m/s^2] and steering rates
        (B,) [rad/s]. With ``prev_accel`` (B,) the acceleration change is limited by ``max_jerk``."""
        _check_state(state)
        p = self.params
        b = state.shape[0]
        accel = np.broadcast_to(np.asarray(accel, float), (b,))
        steer_rate = np.broadcast_to(np.asarray(steer_rate, float), (b,))
        a = self.limit_accel(accel, prev_accel, dt)
        sr = np.clip(steer_rate, -p.max_steer_rate, p.max_steer_rate)
        v0 = state[:, EgoStateIndex.SPEED]
        d0 = state[:, EgoStateIndex.STEER]
        v1 = np.clip(v0 + a * dt, 0.0, p.max_speed)
        d1 = np.clip(d0 + sr * dt, -p.max_steer_rad, p.max_steer_rad)
        v_mid = 0.5 * (v0 + v1)
        yaw_rate = v_mid * np.tan(0.5 * (d0 + d1)) / p.wheel_base_m
        h0 = state[:, EgoStateIndex.HEADING]
        dh = yaw_rate * dt
        h_mid = h0 + 0.5 * dh
        # chord of the arc travelled: length v dt * sinc(dh / 2), along the midpoint heading
        chord = v_mid * dt * np.sinc(dh / (2.0 * np.pi))
        out = np.empty_like(state, dtype=np.float64)
        out[:, EgoStateIndex.X] = state[:, EgoStateIndex.X] + chord * np.cos(h_mid)
        out[:, EgoStateIndex.Y] = state[:, EgoStateIndex.Y] + chord * np.sin(h_mid)
        out[:, EgoStateIndex.HEADING] = wrap_angle(h0 + dh)
        out[:, EgoStateIndex.SPEED] = v1
        out[:, EgoStateIndex.STEER] = d1
        return out

    def limit_accel(self, accel: np.ndarray, prev_accel: np.ndarray | None, dt: float) -> np.ndarray:
        """(B,) accelerations clipped to [max_decel, max_accel] and, given ``prev_accel``, to jerk."""
        p = self.params
        a = np.clip(accel, p.max_decel, p.max_accel)
        if prev_accel is not None:
            a = np.clip(a, prev_accel - p.max_jerk * dt, prev_accel + p.max_jerk * dt)
        return a


@dataclass(frozen=True)
class _Projection:
    """The ego's projection onto (B,) reference paths."""

    lateral_error: np.ndarray  # (B,) [m], positive = ego left of the path
    heading_error: np.ndarray  # (B,) [rad]
    along: np.ndarray  # (B,) [m] arc length of the ego's foot point, 0 at reference row 0
    curvature: np.ndarray  # (B,) [1/m] at the preview point


class LQRTracker:
    """Decoupled LQR trajectory tracker (see the module docstring).

    Lateral defaults follow nuPlan's tracker (weights 1 / 10 / 0, input weight 1).
    ``tracking_horizon`` is the number of reference poses one call looks at.
    """

    def __init__(
        self,
        params: VehicleParams = VehicleParams(),
        tracking_horizon: int = 10,
        q_speed: float = 2.0,
        q_progress: float = 1.0,
        r_accel: float = 1.0,
        fit_steps: int = 10,
        q_lateral: tuple[float, float, float] = (1.0, 10.0, 0.0),
        r_steer_rate: float = 1.0,
        lateral_horizon: int = 20,
        curvature_preview_steps: int = 2,
        dt: float = DT_S,
    ):
        if tracking_horizon < 1 or lateral_horizon < 1:
            raise ValueError(
                f"tracking_horizon {tracking_horizon}, lateral_horizon {lateral_horizon}: must be >= 1"
            )
        self.params = params
        self.tracking_horizon = tracking_horizon
        self.q_speed, self.q_progress, self.r_accel = q_speed, q_progress, r_accel
        if fit_steps < 3:
            raise ValueError(f"fit_steps: {fit_steps}, must be >= 3 (a quadratic fit)")
        self.fit_steps = fit_steps
        self.q_lateral = np.diag(np.asarray(q_lateral, float))
        self.r_steer_rate = r_steer_rate
        self.lateral_horizon = lateral_horizon
        self.curvature_preview_steps = curvature_preview_steps
        self.dt = dt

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

    @cached_property
    def _fit_matrix(self) -> np.ndarray:
        """(3, fit_steps) least-squares map from progress at 0.1 s, 0.2 s, ... to the
        coefficients (s(0), v(0), a) of s(t) = s(0) + v(0) t + a t^2 / 2."""
        t = np.arange(1, self.fit_steps + 1) * self.dt
        return np.linalg.pinv(np.stack([np.ones_like(t), t, 0.5 * t * t], axis=1))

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
    def _project(self, state: np.ndarray, reference: np.ndarray) -> _Projection:
        b, t, _ = reference.shape
        xy = reference[..., :2]
        h = reference[..., 2]
        # a virtual point one step behind row 0 lets the ego sit behind the reference's start
        back = xy[:, :1] - (xy[:, 1:2] - xy[:, :1])
        q = np.concatenate([back, xy], axis=1)  # (B, T + 1, 2)
        qh = np.concatenate([h[:, :1] - wrap_angle(h[:, 1:2] - h[:, :1]), h], axis=1)  # (B, T + 1)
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
        dh_seg = wrap_angle(qh[:, 1:] - qh[:, :-1])  # (B, T)
        h_ref = qh[r, j] + np.clip(uj, 0.0, 1.0) * dh_seg[r, j]
        heading_err = wrap_angle(state[:, 2] - h_ref)
        cum = np.concatenate([np.zeros((b, 1)), np.cumsum(seg_len, axis=1)], axis=1)  # (B, T + 1)
        s_ego = cum[r, j] + uj * seg_len[r, j]
        along = s_ego - cum[:, 1]  # row 0 of the reference is q[:, 1]
        kappa = np.where(short, 0.0, dh_seg / np.maximum(seg_len, 1e-9))
        k_idx = np.minimum(j + self.curvature_preview_steps, t - 1)
        lo = np.minimum(j, t - 1)
        curv = 0.5 * (kappa[r, lo] + kappa[r, k_idx])
        return _Projection(lateral, heading_err, along, curv)

    def control(self, state: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Acceleration (B,) [m/s^2] and steering rate (B,) [rad/s] that track ``reference``.

        ``state``: (B, 5) bicycle states; ``reference``: (B, T, 3) poses x, y [m], heading [rad]
        at 0.1 s, 0.2 s, ... from the present (T >= 2). The outputs are not yet clipped to the
        vehicle's limits (:class:`KinematicBicycle` does that).
        """
        _check_state(state)
        if reference.ndim != 3 or reference.shape[0] != state.shape[0] or reference.shape[2] != 3:
            raise ValueError(f"reference: shape {reference.shape}, expected ({state.shape[0]}, T, 3)")
        if reference.shape[1] < 2:
            raise ValueError(f"reference: {reference.shape[1]} poses, expected at least 2")
        proj = self._project(state, reference)
        v = state[:, EgoStateIndex.SPEED]
        # longitudinal: feed-forward of the reference's acceleration + LQR on progress/speed errors
        b, t, _ = reference.shape
        m = min(self.fit_steps, t)
        seg = np.linalg.norm(np.diff(reference[:, :m, :2], axis=1), axis=-1)  # (B, m - 1)
        s_ref = np.concatenate([np.zeros((b, 1)), np.cumsum(seg, axis=1)], axis=1)  # (B, m)
        fit = (
            self._fit_matrix
            if m == self.fit_steps
            else np.linalg.pinv(
                np.stack(
                    [np.ones(m), np.arange(1, m + 1) * self.dt, 0.5 * (np.arange(1, m + 1) * self.dt) ** 2], 1
                )
            )
        )
        coef = s_ref @ fit.T  # (B, 3): s(0), v(0), a
        k_s, k_v = self._longitudinal_gains
        accel = coef[:, 2] - k_s * (proj.along - coef[:, 0]) - k_v * (v - np.maximum(coef[:, 1], 0.0))
        # lateral: LQR on (e, psi, steer - feed-forward)
        wb = self.params.wheel_base_m
        steer_ff = np.arctan(wb * proj.curvature)
        z = np.stack(
            [proj.lateral_error, proj.heading_error, state[:, EgoStateIndex.STEER] - steer_ff], axis=1
        )
        k = self._gains(v)
        steer_rate = -np.einsum("bk,bk->b", k, z)
        return accel, steer_rate


def _pad_reference(reference: np.ndarray, extra: int) -> np.ndarray:
    """(B, T + extra, 3) the reference extended past its end along its last step (constant velocity)."""
    if extra <= 0:
        return reference
    last = reference[:, -1]
    step = (
        reference[:, -1, :2] - reference[:, -2, :2] if reference.shape[1] >= 2 else np.zeros_like(last[:, :2])
    )
    k = np.arange(1, extra + 1)[None, :, None]
    ext = np.empty((reference.shape[0], extra, 3))
    ext[..., :2] = last[:, None, :2] + k * step[:, None, :]
    ext[..., 2] = last[:, None, 2]
    return np.concatenate([reference, ext], axis=1)


def track(
    state0: np.ndarray,
    reference: np.ndarray,
    steps: int,
    params: VehicleParams = VehicleParams(),
    tracker: LQRTracker | None = None,
    accel0: np.ndarray | None = None,
) -> np.ndarray:
    """(B, steps, 5) states at 0.1 s, 0.2 s, ... of vehicles starting at ``state0`` (B, 5) that
    track ``reference`` (B, T, 3) poses (at 0.1 s, 0.2 s, ... from the start) with the LQR tracker
    and the kinematic bicycle. Past its end the reference is extended at its final velocity.
    ``accel0`` (B,) is the acceleration before the start (for the jerk limit; default unlimited
    at the first step)."""
    _check_state(state0)
    if reference.ndim != 3 or reference.shape[0] != state0.shape[0] or reference.shape[2] != 3:
        raise ValueError(f"reference: shape {reference.shape}, expected ({state0.shape[0]}, T, 3)")
    if reference.shape[1] < 2:
        raise ValueError(f"reference: {reference.shape[1]} poses, expected at least 2")
    tracker = tracker or LQRTracker(params)
    model = KinematicBicycle(params)
    horizon = max(tracker.tracking_horizon, tracker.curvature_preview_steps + 2, 2)
    ref = _pad_reference(reference, steps + horizon - reference.shape[1])
    out = np.empty((state0.shape[0], steps, NUM_EGO_STATE))
    state = state0.astype(np.float64)
    prev = None if accel0 is None else np.asarray(accel0, float)
    for k in range(steps):
        accel, steer_rate = tracker.control(state, ref[:, k : k + horizon])
        applied = model.limit_accel(accel, prev, tracker.dt)
        state = model.step(state, applied, steer_rate, tracker.dt)
        prev = applied
        out[:, k] = state
    return out
