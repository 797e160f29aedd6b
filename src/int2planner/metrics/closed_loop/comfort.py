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
    """nuPlan's Savitzky-Golay call: window cut to the signal, order below the window."""
    w = min(window, len(x))
    p = min(poly, w - 1)
    if deriv > p:  # too short to estimate this derivative
        return np.zeros(len(x))
    return savgol_filter(x, window_length=w, polyorder=p, deriv=deriv, delta=dt)


def state_accelerations(log: EpisodeLog) -> np.ndarray:
    """(F, 2) the ego's state accelerations [lon, lat] [m/s^2] (see the module docstring).

    ``log.ego_accel`` when recorded; else the lon acceleration of frame ``f`` is
    (v[f] - v[f-1]) / dt of the signed forward speed ``v`` (frame 0 repeats frame 1) and the lat
    one is v x the heading's central-difference rate.
    """
    if log.ego_accel is not None:
        return log.ego_accel
    e, dt = log.ego, log.dt
    h = np.unwrap(e[:, AgentState.HEADING])
    v = e[:, AgentState.VX] * np.cos(h) + e[:, AgentState.VY] * np.sin(h)
    lon = np.empty_like(v)
    lon[1:] = np.diff(v) / dt
    lon[0] = lon[1]
    yaw_rate = np.gradient(h, dt)
    return np.stack([lon, v * yaw_rate], axis=-1)


def comfort_signals(ctx: EpisodeContext) -> dict[str, np.ndarray]:
    """Per-frame signals (F,): lon_accel, lat_accel, yaw_rate, yaw_accel, lon_jerk, jerk."""
    log, dt = ctx.log, ctx.log.dt
    acc = state_accelerations(log)
    magnitude = np.hypot(acc[:, AccelIndex.LON], acc[:, AccelIndex.LAT])
    lon = _savgol(acc[:, AccelIndex.LON], ACCEL_WINDOW, 2, 0, dt)
    lat = _savgol(acc[:, AccelIndex.LAT], ACCEL_WINDOW, 2, 0, dt)
    mag = _savgol(magnitude, ACCEL_WINDOW, 2, 0, dt)
    h = np.unwrap(log.ego[:, AgentState.HEADING])
    signals = {
        "lon_accel": lon,
        "lat_accel": lat,
        "yaw_rate": _savgol(h, YAW_WINDOW, 2, 1, dt),
        "yaw_accel": _savgol(h, YAW_WINDOW, 3, 2, dt),
        "lon_jerk": _savgol(np.round(lon, DECIMALS), JERK_WINDOW, 2, 1, dt),
        "jerk": _savgol(np.round(mag, DECIMALS), JERK_WINDOW, 2, 1, dt),
    }
    return {k: np.round(v, DECIMALS) for k, v in signals.items()}


def _inside(x: np.ndarray, lo: float, hi: float) -> bool:
    return bool(np.all((x > lo) & (x < hi)))


def comfort_checks(ctx: EpisodeContext, bounds: ComfortBounds = ComfortBounds()) -> dict[str, bool]:
    """Whether each of the six signals stays strictly within its bounds."""
    s, b = comfort_signals(ctx), bounds
    return {
        "lon_accel": _inside(s["lon_accel"], b.min_lon_accel, b.max_lon_accel),
        "lat_accel": _inside(s["lat_accel"], -b.max_abs_lat_accel, b.max_abs_lat_accel),
        "yaw_rate": _inside(s["yaw_rate"], -b.max_abs_yaw_rate, b.max_abs_yaw_rate),
        "yaw_accel": _inside(s["yaw_accel"], -b.max_abs_yaw_accel, b.max_abs_yaw_accel),
        "lon_jerk": _inside(s["lon_jerk"], -b.max_abs_lon_jerk, b.max_abs_lon_jerk),
        "jerk": _inside(s["jerk"], -b.max_abs_jerk, b.max_abs_jerk),
    }


def ego_is_comfortable(ctx: EpisodeContext, bounds: ComfortBounds = ComfortBounds()) -> float:
    """1 if all six signals are within bounds, else 0."""
    return 1.0 if all(comfort_checks(ctx, bounds).values()) else 0.0
