"""ego_progress_along_expert_route and ego_is_making_progress (nuPlan).

Progress is measured as the change in station along the expert's route: route lanes are laid
end to end, except that a lane reached by a lane change starts at the station of the lane it
leaves (parallel lanes share stations). A pose's station is taken on the nearest route lane in
a window around the previous one, so the projection moves forward with the vehicle.

ratio = min(1, max(ego, 2 m) / max(expert, 2 m)), 0 if the ego's progress is below -2 m;
making progress = ratio >= 0.2.
"""

from __future__ import annotations

import numpy as np
import shapely

from int2planner.metrics.closed_loop.context import EpisodeContext
from int2planner.metrics.closed_loop.mapgeom import MapGeometry
from int2planner.scenario.types import AgentState

MIN_PROGRESS_M = 2.0
MAKING_PROGRESS_RATIO = 0.2


def route_offsets(geom: MapGeometry, route: np.ndarray) -> np.ndarray:
    """(R,) station [m] at the start of each route lane."""
    m = geom.map
    off = np.zeros(len(route))
    for k in range(1, len(route)):
        prev, cur = int(route[k - 1]), int(route[k])
        if cur in (m.left_neighbor[prev], m.right_neighbor[prev]):
            off[k] = off[k - 1]
        else:
            off[k] = off[k - 1] + m.lane_length[prev]
    return off


def stations(geom: MapGeometry, route: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(F,) station [m] of the points ``xy`` (F, 2) along ``route`` (R,) lane indices."""
    off = route_offsets(geom, route)
    lines = [geom.centerlines[int(r)] for r in route]
    out = np.zeros(len(xy))
    cur = 0
    for f, p in enumerate(xy):
        pt = shapely.Point(p)
        lo, hi = max(cur - 1, 0), min(cur + 4, len(route))
        d = [lines[k].distance(pt) for k in range(lo, hi)]
        k = lo + int(np.argmin(d))
        # prefer the later lane on ties (a point at a lane's end is also the next one's start)
        cur = max(k, cur) if abs(d[k - lo] - min(d)) < 1e-6 else k
        out[f] = off[k] + lines[k].project(pt)
    return out


def route_progress(ctx: EpisodeContext, xy: np.ndarray) -> float:
    """Progress [m] along the expert route between the first and the last of ``xy`` (F, 2)."""
    s = stations(ctx.geom, ctx.log.route, xy)
    return float(s[-1] - s[0])


def progress_ratio(ctx: EpisodeContext) -> tuple[float, float, float]:
    """(ratio, ego progress [m], expert progress [m])."""
    log = ctx.log
    ego = route_progress(ctx, log.ego[:, : AgentState.Y + 1])
    expert = route_progress(ctx, log.expert[:, : AgentState.Y + 1])
    if ego < -MIN_PROGRESS_M:
        return 0.0, ego, expert
    ratio = min(1.0, max(ego, MIN_PROGRESS_M) / max(expert, MIN_PROGRESS_M))
    return float(ratio), ego, expert


def ego_progress_along_expert_route(ctx: EpisodeContext) -> float:
    return progress_ratio(ctx)[0]


def ego_is_making_progress(ctx: EpisodeContext) -> float:
    return 1.0 if progress_ratio(ctx)[0] >= MAKING_PROGRESS_RATIO else 0.0
