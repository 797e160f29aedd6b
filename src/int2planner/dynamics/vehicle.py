"""The ego's motion model: bicycle state rows, vehicle limits and a kinematic bicycle.

Everything is vectorised over a batch ``B`` of independent vehicles (e.g. PDM-Closed's proposals).
State rows are (B, 5) with columns :class:`EgoStateIndex`: x, y [m], heading [rad], speed [m/s],
front-wheel steering angle [rad]. The reference point of the state is treated as the rear axle of
the bicycle (scenario boxes give the box centre; at the speeds and curvatures of urban driving the
difference is a few centimetres of lateral offset, which the tracker's feedback removes).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from int2planner.geometry import wrap_angle

DT_S = 0.1


class EgoStateIndex(IntEnum):
    """Columns of a bicycle state row (units: m, m, rad, m/s, rad)."""

    X = 0
    Y = 1
    HEADING = 2
    SPEED = 3
    STEER = 4


NUM_EGO_STATE = len(EgoStateIndex)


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


def check_state(state: np.ndarray) -> None:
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
        check_state(state)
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
