"""driving_direction_compliance (nuPlan): the largest distance driven against the direction of
the ego's lane within any 1 s window: < 2 m -> 1, < 6 m -> 0.5, else 0.

Per frame the progress is the change of the ego centre's arc length along the centreline of its
lane, counted only while the lane stays the same (0 on the first frame in a lane and off-lane).
"""

from __future__ import annotations

import numpy as np

from int2planner.metrics.closed_loop.context import EpisodeContext
from int2planner.scenario.types import AgentState

COMPLIANCE_M = 2.0
VIOLATION_M = 6.0
WINDOW_S = 1.0


def progress_along_lanes(ctx: EpisodeContext) -> np.ndarray:
    """(F,) per-frame progress [m] along the ego's lane direction."""
    lanes = ctx.ego_lane
    xy = ctx.log.ego[:, : AgentState.Y + 1]
    out = np.zeros(len(lanes))
    prev_s = None
    for f in range(len(lanes)):
        if lanes[f] < 0:
            prev_s = None
            continue
        s = ctx.geom.station(int(lanes[f]), xy[f])
        if f > 0 and lanes[f - 1] == lanes[f] and prev_s is not None:
            out[f] = s - prev_s
        prev_s = s
    return out


def max_wrong_way_m(ctx: EpisodeContext) -> float:
    """Largest backwards distance [m] within a 1 s window (nuPlan sums the last n + 1 frames)."""
    p = progress_along_lanes(ctx)
    n = round(WINDOW_S / ctx.log.dt)
    c = np.concatenate([[0.0], np.cumsum(p)])
    idx = np.arange(len(p))
    window = c[idx + 1] - c[np.maximum(idx - n, 0)]
    return float(max(0.0, -window.min()))


def driving_direction_compliance(ctx: EpisodeContext) -> float:
    d = max_wrong_way_m(ctx)
    if d < COMPLIANCE_M:
        return 1.0
    return 0.5 if d < VIOLATION_M else 0.0
