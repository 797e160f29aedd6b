"""drivable_area_compliance (nuPlan): 0 if any ego corner is ever >= 0.3 m outside the drivable
area (the union of drivable lane polygons and junction areas), else 1."""

from __future__ import annotations

import numpy as np

from int2planner.metrics.closed_loop.context import EpisodeContext

MAX_VIOLATION_M = 0.3


def max_corner_distance_outside(ctx: EpisodeContext) -> float:
    """Largest distance [m] of an ego corner outside the drivable area over the episode."""
    return float(np.max(ctx.geom.distance_outside(ctx.ego_corners)))


def drivable_area_compliance(ctx: EpisodeContext) -> float:
    return 0.0 if max_corner_distance_outside(ctx) >= MAX_VIOLATION_M else 1.0
