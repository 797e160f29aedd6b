"""ego_is_comfortable (nuPlan): all six kinematic signals of the ego within bounds.

Signals are Savitzky-Golay derivatives (polynomial order 2, window 15 frames, or the episode if
shorter; order 3 for the yaw acceleration) of the ego's longitudinal speed and unwrapped
heading: longitudinal acceleration in [-4.05, 2.40] m/s^2, |lateral acceleration| (speed x yaw
rate) <= 4.89 m/s^2, |yaw rate| <= 0.95 rad/s, |yaw acceleration| <= 1.93 rad/s^2,
|longitudinal jerk| <= 4.13 m/s^3, |jerk| (of the acceleration magnitude) <= 8.37 m/s^3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

from int2planner.metrics.closed_loop.context import EpisodeContext
from int2planner.scenario.types import AgentState


@dataclass(frozen=True)
class ComfortBounds:
    min_lon_accel: float = -4.05
    max_lon_accel: float = 2.40
    max_abs_lat_accel: float = 4.89
    max_abs_yaw_rate: float = 0.95
    max_abs_yaw_accel: float = 1.93
    max_abs_lon_jerk: float = 4.13
    max_abs_jerk: float = 8.37


WINDOW = 15


def _deriv(x: np.ndarray, dt: float, order: int, poly: int = 2) -> np.ndarray:
    n = len(x)
    w = min(WINDOW, n if n % 2 == 1 else n - 1)
    if w <= poly:
        return np.zeros(n) if order > 0 else x
    return savgol_filter(x, window_length=w, polyorder=poly, deriv=order, delta=dt)


def comfort_signals(ctx: EpisodeContext) -> dict[str, np.ndarray]:
    """Per-frame signals (F,): lon_accel, lat_accel, yaw_rate, yaw_accel, lon_jerk, jerk."""
    e, dt = ctx.log.ego, ctx.log.dt
    h = np.unwrap(e[:, AgentState.HEADING])
    fwd = np.stack([np.cos(h), np.sin(h)], -1)
    v_lon = np.sum(e[:, AgentState.VX : AgentState.VY + 1] * fwd, -1)
    lon_accel = _deriv(v_lon, dt, 1)
    yaw_rate = _deriv(h, dt, 1)
    yaw_accel = _deriv(h, dt, 2, poly=3)
    lat_accel = v_lon * yaw_rate
    return {
        "lon_accel": lon_accel,
        "lat_accel": lat_accel,
        "yaw_rate": yaw_rate,
        "yaw_accel": yaw_accel,
        "lon_jerk": _deriv(lon_accel, dt, 1),
        "jerk": _deriv(np.hypot(lon_accel, lat_accel), dt, 1),
    }


def ego_is_comfortable(ctx: EpisodeContext, bounds: ComfortBounds = ComfortBounds()) -> float:
    s = comfort_signals(ctx)
    b = bounds
    ok = (
        s["lon_accel"].min() >= b.min_lon_accel
        and s["lon_accel"].max() <= b.max_lon_accel
        and np.abs(s["lat_accel"]).max() <= b.max_abs_lat_accel
        and np.abs(s["yaw_rate"]).max() <= b.max_abs_yaw_rate
        and np.abs(s["yaw_accel"]).max() <= b.max_abs_yaw_accel
        and np.abs(s["lon_jerk"]).max() <= b.max_abs_lon_jerk
        and np.abs(s["jerk"]).max() <= b.max_abs_jerk
    )
    return 1.0 if ok else 0.0
