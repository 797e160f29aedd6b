"""nuPlan's closed-loop score of one episode: product of the multipliers x weighted mean."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from int2planner.metrics.closed_loop.collisions import find_collisions, no_ego_at_fault_collisions
from int2planner.metrics.closed_loop.comfort import ego_is_comfortable
from int2planner.metrics.closed_loop.context import EpisodeContext
from int2planner.metrics.closed_loop.drivable_area import (
    drivable_area_compliance,
    max_corner_distance_outside,
)
from int2planner.metrics.closed_loop.driving_direction import driving_direction_compliance
from int2planner.metrics.closed_loop.episode import EpisodeLog
from int2planner.metrics.closed_loop.progress import MAKING_PROGRESS_RATIO, progress_ratio
from int2planner.metrics.closed_loop.speed_limit import speed_limit_compliance
from int2planner.metrics.closed_loop.ttc import time_to_collision, time_to_collision_within_bound


class MetricName(StrEnum):
    """The eight metrics of the closed-loop score (the keys of the ``simulate`` JSON)."""

    NO_EGO_AT_FAULT_COLLISIONS = "no_ego_at_fault_collisions"
    DRIVABLE_AREA_COMPLIANCE = "drivable_area_compliance"
    DRIVING_DIRECTION_COMPLIANCE = "driving_direction_compliance"
    EGO_IS_MAKING_PROGRESS = "ego_is_making_progress"
    EGO_PROGRESS = "ego_progress"
    TIME_TO_COLLISION_WITHIN_BOUND = "time_to_collision_within_bound"
    SPEED_LIMIT_COMPLIANCE = "speed_limit_compliance"
    EGO_IS_COMFORTABLE = "ego_is_comfortable"


MULTIPLIERS = (
    MetricName.NO_EGO_AT_FAULT_COLLISIONS,
    MetricName.DRIVABLE_AREA_COMPLIANCE,
    MetricName.DRIVING_DIRECTION_COMPLIANCE,
    MetricName.EGO_IS_MAKING_PROGRESS,
)
WEIGHTS = {
    MetricName.EGO_PROGRESS: 5.0,
    MetricName.TIME_TO_COLLISION_WITHIN_BOUND: 5.0,
    MetricName.SPEED_LIMIT_COMPLIANCE: 4.0,
    MetricName.EGO_IS_COMFORTABLE: 2.0,
}


def combine(metrics: dict[str, float]) -> float:
    """Product of the multipliers x weighted mean of the weighted metrics."""
    product = 1.0
    for name in MULTIPLIERS:
        product *= metrics[name]
    total = sum(WEIGHTS.values())
    return product * sum(w * metrics[name] for name, w in WEIGHTS.items()) / total


@dataclass(frozen=True)
class EpisodeScore:
    score: float
    metrics: dict[str, float]
    details: dict[str, float] = field(default_factory=dict)


def score_episode(log: EpisodeLog) -> EpisodeScore:
    """All eight metrics of ``log``, the combined score and a few diagnostic values."""
    ctx = EpisodeContext(log)
    collisions = find_collisions(ctx)
    ratio, ego_m, expert_m = progress_ratio(ctx)
    ttc = time_to_collision(ctx, collisions)
    metrics = {
        MetricName.NO_EGO_AT_FAULT_COLLISIONS: no_ego_at_fault_collisions(ctx, collisions),
        MetricName.DRIVABLE_AREA_COMPLIANCE: drivable_area_compliance(ctx),
        MetricName.DRIVING_DIRECTION_COMPLIANCE: driving_direction_compliance(ctx),
        MetricName.EGO_IS_MAKING_PROGRESS: 1.0 if ratio >= MAKING_PROGRESS_RATIO else 0.0,
        MetricName.EGO_PROGRESS: ratio,
        MetricName.TIME_TO_COLLISION_WITHIN_BOUND: time_to_collision_within_bound(ctx, collisions),
        MetricName.SPEED_LIMIT_COMPLIANCE: speed_limit_compliance(ctx),
        MetricName.EGO_IS_COMFORTABLE: ego_is_comfortable(ctx),
    }
    metrics = {str(k): float(v) for k, v in metrics.items()}
    details = {
        "collisions": float(len(collisions)),
        "at_fault_collisions": float(sum(c.at_fault for c in collisions)),
        "ego_progress_m": ego_m,
        "expert_progress_m": expert_m,
        "min_ttc_s": float(ttc.min()) if len(ttc) else float("inf"),
        "max_corner_outside_m": max_corner_distance_outside(ctx),
    }
    return EpisodeScore(score=combine(metrics), metrics=metrics, details=details)
