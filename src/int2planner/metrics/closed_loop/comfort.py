"""ego_is_comfortable (nuPlan): all six kinematic signals of the ego strictly within bounds.

nuPlan's method (nuplan-devkit ``state_extractors.py`` and the six ``ego_*`` within-bound
metrics), applied to the ego's *state accelerations*, not to differentiated speed:

- longitudinal / lateral acceleration: the state's acceleration in the ego frame, smoothed by a
  Savitzky-Golay filter (polynomial order 2, window 8 frames or the episode if shorter);
- jerk / longitudinal jerk: the first derivative (order 2, window 15) of the smoothed
  acceleration magnitude / longitudinal acceleration;
- yaw rate / yaw acceleration: the first / second derivative of the unwrapped heading (order 2 /
  3, window 5: nuPlan passes no window to its derivative there, so its default of 5 applies);
- every value rounded to 8 decimals; within bounds means strictly inside: lon accel in
  (-4.05, 2.40) m/s^2, |lat accel| < 4.89 m/s^2, |yaw rate| < 0.95 rad/s, |yaw accel| < 1.93
  rad/s^2, |lon jerk| < 4.13 m/s^3, |jerk| < 8.37 m/s^3.

The state accelerations are ``EpisodeLog.ego_accel`` where the simulator recorded them, else
those of a kinematic vehicle moving as logged (:func:`state_accelerations`): the longitudinal one
is the change of the signed forward speed over the step into the frame (what a forward-Euler
bicycle holds in its state), the lateral one is speed x yaw rate, the centripetal term of a
kinematic bicycle (``DynamicCarState.build_from_cog``). nuPlan's own bicycle propagation sets
the lateral acceleration of a simulated ego to 0 (its logged egos keep theirs); we do not copy
that, since it would make the lateral bound hold for every planner by construction.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from scipy.signal import savgol_filter

from int2planner.metrics.closed_loop.context import EpisodeContext
from int2planner.metrics.closed_loop.episode import EpisodeLog
from int2planner.scenario.types import AgentState


@dataclass(frozen=True)
class ComfortBounds:
    """nuPlan's comfort bounds (m/s^2, m/s^3, rad/s, rad/s^2); each is an open interval."""

    min_lon_accel: float = -4.05
    max_lon_accel: float = 2.40
    max_abs_lat_accel: float = 4.89
    max_abs_yaw_rate: float = 0.95
    max_abs_yaw_accel: float = 1.93
    max_abs_lon_jerk: float = 4.13
    max_abs_jerk: float = 8.37


class AccelIndex(IntEnum):
    """Columns of ``EpisodeLog.ego_accel`` (ego frame, m/s^2)."""

    LON = 0
    LAT = 1


ACCEL_WINDOW = 8  # smoothing of the state accelerations
JERK_WINDOW = 15  # derivative of the smoothed accelerations
YAW_WINDOW = 5  # derivatives of the heading (nuPlan's approximate_derivatives default)
DECIMALS = 8


def _savgol(x: np.ndarray, window: int, poly: int, deriv: int, dt: float) -> np.ndarray:
    """nuPlan's Savitzky-Golay call along the last axis: window cut to the signal, order below it."""
    w = min(window, x.shape[-1])
    p = min(poly, w - 1)
    if deriv > p:  # too short to estimate this derivative
        return np.zeros_like(x)
    return savgol_filter(x, window_length=w, polyorder=p, deriv=deriv, delta=dt, axis=-1)


def kinematic_accelerations(heading: np.ndarray, speed: np.ndarray, dt: float) -> np.ndarray:
    """(..., F, 2) state accelerations [lon, lat] [m/s^2] of a kinematic vehicle.

    ``heading`` (..., F) [rad] (unwrapped or not), ``speed`` (..., F) signed forward speed [m/s],
    F >= 2. The lon acceleration of frame ``f`` is (v[f] - v[f-1]) / dt (frame 0 repeats frame 1),
    the lat one v x the heading's central-difference rate.
    """
    h = np.unwrap(heading, axis=-1)
    lon = np.empty_like(speed, dtype=float)
    lon[..., 1:] = np.diff(speed, axis=-1) / dt
    lon[..., 0] = lon[..., 1]
    yaw_rate = np.gradient(h, dt, axis=-1)
    return np.stack([lon, speed * yaw_rate], axis=-1)


def state_accelerations(log: EpisodeLog) -> np.ndarray:
    """(F, 2) the ego's state accelerations [lon, lat] [m/s^2]: ``log.ego_accel`` when recorded,
    else :func:`kinematic_accelerations` of its poses and signed forward speed."""
    if log.ego_accel is not None:
        return log.ego_accel
    e = log.ego
    h = e[:, AgentState.HEADING]
    v = e[:, AgentState.VX] * np.cos(h) + e[:, AgentState.VY] * np.sin(h)
    return kinematic_accelerations(h, v, log.dt)


def signals_from_states(heading: np.ndarray, accel: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """nuPlan's six comfort signals (..., F) from headings (..., F) [rad] and state accelerations
    (..., F, 2) [lon, lat] [m/s^2] (see the module docstring): lon_accel, lat_accel, yaw_rate,
    yaw_accel, lon_jerk, jerk."""
    magnitude = np.hypot(accel[..., AccelIndex.LON], accel[..., AccelIndex.LAT])
    lon = np.round(_savgol(accel[..., AccelIndex.LON], ACCEL_WINDOW, 2, 0, dt), DECIMALS)
    lat = np.round(_savgol(accel[..., AccelIndex.LAT], ACCEL_WINDOW, 2, 0, dt), DECIMALS)
    mag = np.round(_savgol(magnitude, ACCEL_WINDOW, 2, 0, dt), DECIMALS)
    h = np.unwrap(heading, axis=-1)
    signals = {
        "lon_accel": lon,
        "lat_accel": lat,
        "yaw_rate": _savgol(h, YAW_WINDOW, 2, 1, dt),
        "yaw_accel": _savgol(h, YAW_WINDOW, 3, 2, dt),
        "lon_jerk": _savgol(lon, JERK_WINDOW, 2, 1, dt),
        "jerk": _savgol(mag, JERK_WINDOW, 2, 1, dt),
    }
    return {k: np.round(v, DECIMALS) for k, v in signals.items()}


def comfort_signals(ctx: EpisodeContext) -> dict[str, np.ndarray]:
    """Per-frame signals (F,) of the episode's ego (:func:`signals_from_states`)."""
    log = ctx.log
    return signals_from_states(log.ego[:, AgentState.HEADING], state_accelerations(log), log.dt)


def _inside(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return np.all((x > lo) & (x < hi), axis=-1)


def within_bounds(
    signals: dict[str, np.ndarray], bounds: ComfortBounds = ComfortBounds()
) -> dict[str, np.ndarray]:
    """Per signal, (...) bool: it stays strictly within its bounds over the last axis."""
    s, b = signals, bounds
    return {
        "lon_accel": _inside(s["lon_accel"], b.min_lon_accel, b.max_lon_accel),
        "lat_accel": _inside(s["lat_accel"], -b.max_abs_lat_accel, b.max_abs_lat_accel),
        "yaw_rate": _inside(s["yaw_rate"], -b.max_abs_yaw_rate, b.max_abs_yaw_rate),
        "yaw_accel": _inside(s["yaw_accel"], -b.max_abs_yaw_accel, b.max_abs_yaw_accel),
        "lon_jerk": _inside(s["lon_jerk"], -b.max_abs_lon_jerk, b.max_abs_lon_jerk),
        "jerk": _inside(s["jerk"], -b.max_abs_jerk, b.max_abs_jerk),
    }


def comfort_checks(ctx: EpisodeContext, bounds: ComfortBounds = ComfortBounds()) -> dict[str, bool]:
    """Whether each of the six signals of the episode's ego stays strictly within its bounds."""
    return {k: bool(v) for k, v in within_bounds(comfort_signals(ctx), bounds).items()}


def ego_is_comfortable(ctx: EpisodeContext, bounds: ComfortBounds = ComfortBounds()) -> float:
    """1 if all six signals are within bounds, else 0."""
    return 1.0 if all(comfort_checks(ctx, bounds).values()) else 0.0
