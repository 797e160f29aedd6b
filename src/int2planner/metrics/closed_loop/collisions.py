"""no_ego_at_fault_collisions (nuPlan): collisions of the ego's box, classified and counted.

Each track's collision counts once (its first frame of contact). A collision is classified at
that frame: ego stopped (speed <= 0.05 m/s) -> STOPPED_EGO; else track stopped -> STOPPED_TRACK;
else track behind the ego (the angle between the ego's heading and the direction from its rear
axle to the track's centre > 150 deg, nuPlan's convention) -> ACTIVE_REAR; else the ego's front bumper
touches the track -> ACTIVE_FRONT; else ACTIVE_LATERAL. At fault: ACTIVE_FRONT, STOPPED_TRACK, and
ACTIVE_LATERAL while the ego is not within one lane. Score = product over the classes VRU /
vehicle / object of max(0, 1 - n / (threshold + 1)), thresholds 0 / 0 / 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import shapely

from int2planner.geometry import Corner, boxes_overlap, relative_angle
from int2planner.metrics.closed_loop.context import EpisodeContext
from int2planner.scenario.types import AgentState, AgentType

STOPPED_SPEED_MPS = 5e-2
BEHIND_ANGLE_RAD = np.deg2rad(150.0)


class CollisionType(IntEnum):
    STOPPED_EGO = 0
    STOPPED_TRACK = 1
    ACTIVE_FRONT = 2
    ACTIVE_REAR = 3
    ACTIVE_LATERAL = 4


class CollisionClass(IntEnum):
    """nuPlan's collision classes and their allowed counts (:data:`THRESHOLDS`)."""

    VRU = 0
    VEHICLE = 1
    OBJECT = 2


THRESHOLDS = {CollisionClass.VRU: 0, CollisionClass.VEHICLE: 0, CollisionClass.OBJECT: 1}


def collision_class(t: AgentType) -> CollisionClass:
    if t.is_vulnerable:
        return CollisionClass.VRU
    if t.is_vehicle:
        return CollisionClass.VEHICLE
    return CollisionClass.OBJECT


@dataclass(frozen=True)
class Collision:
    frame: int
    agent: int  # row in the episode's agents
    kind: CollisionType
    at_fault: bool


def overlaps(ctx: EpisodeContext) -> np.ndarray:
    """(N, F) bool, the ego's box overlaps agent ``n`` at frame ``f`` (valid frames only)."""
    a = ctx.log.agents
    if a.num_agents == 0:
        return np.zeros((0, ctx.log.num_frames), bool)
    hit = boxes_overlap(ctx.ego_corners[None], ctx.agent_corners)
    return hit & a.valid


def find_collisions(ctx: EpisodeContext) -> list[Collision]:
    """Every track's first collision with the ego, classified (see the module docstring)."""
    log = ctx.log
    hit = overlaps(ctx)
    out: list[Collision] = []
    speed = log.ego_speed
    for n in np.flatnonzero(hit.any(axis=1)):
        f = int(np.argmax(hit[n]))
        kind = classify(ctx, f, int(n), speed[f])
        lateral_fault = kind == CollisionType.ACTIVE_LATERAL and not ctx.in_one_lane[f]
        fault = kind in (CollisionType.ACTIVE_FRONT, CollisionType.STOPPED_TRACK) or lateral_fault
        out.append(Collision(f, int(n), kind, bool(fault)))
    return sorted(out, key=lambda c: (c.frame, c.agent))


def classify(ctx: EpisodeContext, f: int, n: int, ego_speed: float) -> CollisionType:
    a = ctx.log.agents
    if ego_speed <= STOPPED_SPEED_MPS:
        return CollisionType.STOPPED_EGO
    if AgentType(int(a.types[n])) == AgentType.STATIC or a.speed[n, f] <= STOPPED_SPEED_MPS:
        return CollisionType.STOPPED_TRACK
    ang = relative_angle(ctx.ego_rear_axle[f], ctx.log.ego[f, AgentState.HEADING], a.xy[n, f])
    if ang > BEHIND_ANGLE_RAD:
        return CollisionType.ACTIVE_REAR
    c = ctx.ego_corners[f]
    bumper = shapely.LineString([c[Corner.FRONT_LEFT], c[Corner.FRONT_RIGHT]])
    if bumper.intersects(shapely.Polygon(ctx.agent_corners[n, f])):
        return CollisionType.ACTIVE_FRONT
    return CollisionType.ACTIVE_LATERAL


def at_fault_counts(ctx: EpisodeContext, collisions: list[Collision]) -> dict[CollisionClass, int]:
    counts = dict.fromkeys(CollisionClass, 0)
    for c in collisions:
        if c.at_fault:
            counts[collision_class(AgentType(int(ctx.log.agents.types[c.agent])))] += 1
    return counts


def no_ego_at_fault_collisions(ctx: EpisodeContext, collisions: list[Collision] | None = None) -> float:
    """1, 0.5 or 0 (see the module docstring)."""
    collisions = find_collisions(ctx) if collisions is None else collisions
    counts = at_fault_counts(ctx, collisions)
    score = 1.0
    for cls, n in counts.items():
        score *= max(0.0, 1.0 - n / (THRESHOLDS[cls] + 1))
    return score
