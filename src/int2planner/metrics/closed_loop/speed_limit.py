"""speed_limit_compliance (nuPlan): max(0, 1 - sum(overspeed) dt / (2.23 m/s x duration)).

Per frame the limit is that of the ego centre's lane; on a junction connector the largest limit
of the lanes entering and leaving it (nuPlan's rule); no limit (NaN, or off-lane) -> no overspeed.
"""

from __future__ import annotations

import numpy as np

from int2planner.metrics.closed_loop.context import EpisodeContext
from int2planner.scenario.types import LaneKind

MAX_OVERSPEED_MPS = 2.23


def lane_speed_limit(ctx: EpisodeContext, lane: int) -> float:
    m = ctx.log.map
    if lane < 0:
        return np.nan
    if m.kind[lane] != LaneKind.CONNECTOR:
        return float(m.speed_limit[lane])
    around = np.concatenate([m.predecessors[lane], m.successors[lane]]).astype(np.int64)
    lim = m.speed_limit[around] if around.size else m.speed_limit[[lane]]
    lim = lim[np.isfinite(lim)]
    return float(lim.max()) if lim.size else float(m.speed_limit[lane])


def overspeed(ctx: EpisodeContext) -> np.ndarray:
    """(F,) speed above the limit [m/s] per frame (0 when under or unknown)."""
    limits = np.array([lane_speed_limit(ctx, int(lane)) for lane in ctx.ego_lane])
    over = ctx.log.ego_speed - limits
    return np.where(np.isfinite(over) & (over > 0), over, 0.0)


def speed_limit_compliance(ctx: EpisodeContext) -> float:
    duration = ctx.log.duration_s
    if duration <= 0:
        return 1.0
    loss = overspeed(ctx).sum() * ctx.log.dt / (MAX_OVERSPEED_MPS * duration)
    return float(max(0.0, 1.0 - loss))
