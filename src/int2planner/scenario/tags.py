"""Scenario-type tags (nuPlan's Val14 types) derived from the ego's motion and surroundings.

Each tag is a small predicate over a :class:`TagContext` computed once per scenario; thresholds
follow nuPlan's scenario-type descriptions where they give one (speeds, distances), otherwise
they are ours and named below. ``traversing_pickup_dropoff`` needs pick-up/drop-off zones, which
neither SUMO nor our map contract has, so it is never tagged.

Every quantity is measured from t0 (``current_index``) over the future unless stated.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from int2planner.geometry import wrap_angle
from int2planner.scenario.containers import Scenario
from int2planner.scenario.types import AgentState, AgentType, LaneKind, ScenarioType

DT = 0.1
HIGH_SPEED_MPS = 9.0  # nuPlan high_magnitude_speed
LOW_SPEED_RANGE_MPS = (0.3, 1.2)  # nuPlan low_magnitude_speed
STOPPED_MPS = 0.3
HIGH_LAT_ACCEL_MPS2 = 1.5  # nuPlan high_lateral_acceleration lower bound
LEAD_LATERAL_M = 1.8  # a lead is within half a lane of the ego's centre line
LEAD_RANGE_M = 15.0
LONG_VEHICLE_M = 8.0  # nuPlan behind_long_vehicle: a vehicle longer than 8 m ...
LONG_VEHICLE_RANGE_M = (3.0, 10.0)  # ... 3-10 m ahead
NEAR_RADIUS_M = 15.0
NEAR_COUNT = 5
STATIONARY_TRAFFIC_RADIUS_M = 20.0
STATIONARY_TRAFFIC_COUNT = 3
TURN_RAD = np.radians(45.0)
STRAIGHT_RAD = np.radians(20.0)
START_HORIZON_S = 4.0  # a turn/traversal is "starting" if its connector is reached within 4 s
PEDESTRIAN_AHEAD_M = 15.0

VEHICLE_TYPES = (AgentType.CAR, AgentType.BUS, AgentType.TRUCK, AgentType.TRICYCLE)


def _wrap(a: np.ndarray | float) -> np.ndarray:
    return wrap_angle(a)


@dataclass(frozen=True)
class TagContext:
    """Precomputed views of a scenario for the tag predicates (ego frame at each step)."""

    scenario: Scenario

    @cached_property
    def c(self) -> int:
        return self.scenario.current_index

    @cached_property
    def ego(self) -> np.ndarray:
        """(T, S) ego states."""
        return self.scenario.ego_states

    @cached_property
    def speed(self) -> np.ndarray:
        return np.linalg.norm(self.ego[:, AgentState.VX : AgentState.VY + 1], axis=1)

    @cached_property
    def future(self) -> slice:
        return slice(self.c, None)

    @cached_property
    def yaw_rate(self) -> np.ndarray:
        h = np.unwrap(self.ego[:, AgentState.HEADING])
        return np.gradient(h, DT)

    @cached_property
    def others(self) -> np.ndarray:
        """(N,) indices of agents other than the ego."""
        n = self.scenario.agents.num_agents
        return np.array([i for i in range(n) if i != self.scenario.ego_index], np.int64)

    @cached_property
    def rel(self) -> np.ndarray:
        """(N, T, 2) other agents' centres in the ego frame of the same step (x ahead, y left)."""
        a = self.scenario.agents
        d = a.xy[self.others] - self.ego[None, :, :2]
        h = self.ego[:, AgentState.HEADING]
        cos, sin = np.cos(h)[None], np.sin(h)[None]
        return np.stack([d[..., 0] * cos + d[..., 1] * sin, -d[..., 0] * sin + d[..., 1] * cos], axis=-1)

    @cached_property
    def valid(self) -> np.ndarray:
        return self.scenario.agents.valid[self.others]

    @cached_property
    def other_types(self) -> np.ndarray:
        return self.scenario.agents.types[self.others]

    @cached_property
    def is_vehicle(self) -> np.ndarray:
        return np.isin(self.other_types, VEHICLE_TYPES)

    @cached_property
    def heading_diff(self) -> np.ndarray:
        """(N, T) |heading of agent - heading of ego|."""
        a = self.scenario.agents
        return np.abs(_wrap(a.heading[self.others] - self.ego[None, :, AgentState.HEADING]))

    @cached_property
    def gap(self) -> np.ndarray:
        """(N, T) bumper-to-bumper gap to each agent if it is a lead (same direction, ahead, within
        half a lane laterally), else inf."""
        a = self.scenario.agents
        half = 0.5 * (a.length[self.others][:, None] + a.length[self.scenario.ego_index])
        x, y = self.rel[..., 0], self.rel[..., 1]
        lead = self.valid & (x > 0) & (np.abs(y) < LEAD_LATERAL_M) & (self.heading_diff < np.radians(30))
        return np.where(lead, x - half, np.inf)

    @cached_property
    def lead(self) -> tuple[np.ndarray, np.ndarray]:
        """(T,) index into ``others`` of the nearest lead vehicle (-1 none) and its gap [m]."""
        g = np.where(self.is_vehicle[:, None], self.gap, np.inf)
        if g.shape[0] == 0:
            t = self.ego.shape[0]
            return np.full(t, -1), np.full(t, np.inf)
        idx = np.argmin(g, axis=0)
        best = g[idx, np.arange(g.shape[1])]
        return np.where(np.isfinite(best), idx, -1), best

    @cached_property
    def travelled(self) -> np.ndarray:
        """(T_future,) distance driven since t0 [m]."""
        xy = self.ego[self.c :, :2]
        return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])

    @cached_property
    def route_lanes_ahead(self) -> list[tuple[int, float, float]]:
        """Primary-route lanes with (lane, start, end) arclength from the ego at t0 [m]."""
        m = self.scenario.map
        lanes = self.scenario.route.primary.tolist()
        if not lanes:
            return []
        first = m.centerline[lanes[0]]
        p = self.ego[self.c, :2]
        seg = np.linalg.norm(np.diff(first, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        k = int(np.argmin(np.linalg.norm(first - p, axis=1)))
        s = -cum[k]
        out = []
        for i, lane in enumerate(lanes):
            if i > 0 and self._is_neighbor(lanes[i - 1], lane):
                # a lane change: the new lane runs beside the previous one, not after it
                _prev_lane, prev_start, _prev_end = out[-1]
                out.append((lane, prev_start, prev_start + float(m.lane_length[lane])))
                s = out[-1][2]
                continue
            length = float(m.lane_length[lane])
            out.append((lane, s, s + length))
            s += length
        return out

    def _is_neighbor(self, a: int, b: int) -> bool:
        m = self.scenario.map
        return b in (int(m.left_neighbor[a]), int(m.right_neighbor[a]))

    def connectors_within(self, horizon_s: float) -> list[int]:
        """Connector lanes of the primary route reached within ``horizon_s`` of driving."""
        t = min(round(horizon_s / DT), len(self.travelled) - 1)
        reach = self.travelled[t] + 1.0
        m = self.scenario.map
        return [
            lane
            for lane, start, end in self.route_lanes_ahead
            if m.kind[lane] == LaneKind.CONNECTOR and start <= reach and end >= 0.0
        ]

    def lane_turn(self, lane: int) -> float:
        """Signed heading change along a lane [rad] (left positive)."""
        pts = self.scenario.map.centerline[lane]
        a, b = pts[1] - pts[0], pts[-1] - pts[-2]
        return float(_wrap(np.arctan2(b[1], b[0]) - np.arctan2(a[1], a[0])))


def _turning(ctx: TagContext, sign: float) -> bool:
    return any(sign * ctx.lane_turn(lane) > TURN_RAD for lane in ctx.connectors_within(START_HORIZON_S))


def starting_left_turn(ctx: TagContext) -> bool:
    return _turning(ctx, +1.0)


def starting_right_turn(ctx: TagContext) -> bool:
    return _turning(ctx, -1.0)


def starting_straight_traffic_light_intersection_traversal(ctx: TagContext) -> bool:
    controlled = set(ctx.scenario.traffic_lights.lane_index.tolist())
    return any(
        lane in controlled and abs(ctx.lane_turn(lane)) < STRAIGHT_RAD
        for lane in ctx.connectors_within(START_HORIZON_S)
    )


def high_magnitude_speed(ctx: TagContext) -> bool:
    return bool(ctx.speed[ctx.c] > HIGH_SPEED_MPS)


def low_magnitude_speed(ctx: TagContext) -> bool:
    lo, hi = LOW_SPEED_RANGE_MPS
    return bool(lo < ctx.speed[ctx.c] < hi)


def high_lateral_acceleration(ctx: TagContext) -> bool:
    lat = np.abs(ctx.speed * ctx.yaw_rate)[ctx.future]
    # sustained for 0.5 s, so that a noisy heading does not count
    k = 5
    if len(lat) < k:
        return False
    sustained = np.convolve(lat > HIGH_LAT_ACCEL_MPS2, np.ones(k), mode="valid") >= k
    return bool(sustained.any())


def stopping_with_lead(ctx: TagContext) -> bool:
    v = ctx.speed[ctx.future]
    if v[0] < 1.0:
        return False
    stop = np.flatnonzero(v < STOPPED_MPS)
    if stop.size == 0:
        return False
    t = ctx.c + int(stop[0])
    idx, gap = ctx.lead
    return bool(idx[t] >= 0 and gap[t] < LEAD_RANGE_M)


def following_lane_with_lead(ctx: TagContext) -> bool:
    if changing_lane(ctx) or ctx.speed[ctx.c] < 3.5:
        return False
    idx, gap = ctx.lead
    t = ctx.c
    if idx[t] < 0 or gap[t] > LEAD_RANGE_M:
        return False
    lead_speed = ctx.scenario.agents.speed[ctx.others[idx[t]], t]
    return bool(lead_speed > 3.5)


def behind_long_vehicle(ctx: TagContext) -> bool:
    a = ctx.scenario.agents
    long = a.length[ctx.others] > LONG_VEHICLE_M
    lo, hi = LONG_VEHICLE_RANGE_M
    g = ctx.gap[:, ctx.c]
    return bool(np.any(long & (g > lo) & (g < hi)))


def near_multiple_vehicles(ctx: TagContext) -> bool:
    if ctx.speed[ctx.c] < 2.0:
        return False
    t = ctx.c
    d = np.linalg.norm(ctx.rel[:, t], axis=1)
    moving = ctx.scenario.agents.speed[ctx.others, t] > 0.5
    near = ctx.valid[:, t] & ctx.is_vehicle & moving & (d < NEAR_RADIUS_M)
    return bool(near.sum() >= NEAR_COUNT)


def stationary_in_traffic(ctx: TagContext) -> bool:
    lo, hi = max(0, ctx.c - 10), ctx.c + 11
    if ctx.speed[lo:hi].max() > STOPPED_MPS:
        return False
    t = ctx.c
    d = np.linalg.norm(ctx.rel[:, t], axis=1)
    near = ctx.valid[:, t] & ctx.is_vehicle & (d < STATIONARY_TRAFFIC_RADIUS_M)
    return bool(near.sum() >= STATIONARY_TRAFFIC_COUNT)


def changing_lane(ctx: TagContext) -> bool:
    """The primary route changes to a neighbouring lane within the distance the ego drives."""
    reach = ctx.travelled[-1]
    lanes = ctx.route_lanes_ahead
    for (a, _, _), (b, start, _) in itertools.pairwise(lanes):
        if start > reach:
            break
        if ctx._is_neighbor(a, b):
            return True
    return False


def waiting_for_pedestrian_to_cross(ctx: TagContext) -> bool:
    t_end = min(ctx.c + 21, len(ctx.speed))
    slow = np.flatnonzero(ctx.speed[ctx.c : t_end] < 1.0)
    if slow.size == 0:
        return False
    t = ctx.c + int(slow[0])
    ped = (ctx.other_types == AgentType.PEDESTRIAN) & ctx.valid[:, t]
    x, y = ctx.rel[:, t, 0], ctx.rel[:, t, 1]
    ahead = ped & (x > 0) & (x < PEDESTRIAN_AHEAD_M) & (np.abs(y) < 6.0)
    if not ahead.any():
        return False
    # crossing: moving across the ego's heading, or standing on a crosswalk
    cross = np.abs(np.sin(ctx.heading_diff[:, t])) > np.sin(np.radians(45))
    return bool(np.any(ahead & (cross | _on_crosswalk(ctx, t))))


def _on_crosswalk(ctx: TagContext, t: int) -> np.ndarray:
    m = ctx.scenario.map
    xy = ctx.scenario.agents.xy[ctx.others, t]
    out = np.zeros(len(xy), bool)
    cw = np.flatnonzero(m.kind == LaneKind.CROSSWALK)
    for lane in cw:
        c = m.centerline[lane]
        half = np.linalg.norm(m.left_boundary[lane][0] - m.right_boundary[lane][0]) / 2
        a, b = c[0], c[-1]
        d = b - a
        tt = np.clip(((xy - a) @ d) / max(float(d @ d), 1e-9), 0, 1)
        out |= np.linalg.norm(a + tt[:, None] * d - xy, axis=1) <= half
    return out


TAGGERS: dict[ScenarioType, Callable[[TagContext], bool]] = {
    ScenarioType.STARTING_LEFT_TURN: starting_left_turn,
    ScenarioType.STARTING_RIGHT_TURN: starting_right_turn,
    ScenarioType.STARTING_STRAIGHT_TRAFFIC_LIGHT_INTERSECTION_TRAVERSAL: (
        starting_straight_traffic_light_intersection_traversal
    ),
    ScenarioType.STOPPING_WITH_LEAD: stopping_with_lead,
    ScenarioType.HIGH_LATERAL_ACCELERATION: high_lateral_acceleration,
    ScenarioType.HIGH_MAGNITUDE_SPEED: high_magnitude_speed,
    ScenarioType.LOW_MAGNITUDE_SPEED: low_magnitude_speed,
    ScenarioType.WAITING_FOR_PEDESTRIAN_TO_CROSS: waiting_for_pedestrian_to_cross,
    ScenarioType.BEHIND_LONG_VEHICLE: behind_long_vehicle,
    ScenarioType.STATIONARY_IN_TRAFFIC: stationary_in_traffic,
    ScenarioType.NEAR_MULTIPLE_VEHICLES: near_multiple_vehicles,
    ScenarioType.CHANGING_LANE: changing_lane,
    ScenarioType.FOLLOWING_LANE_WITH_LEAD: following_lane_with_lead,
}


def tag_scenario(scenario: Scenario) -> tuple[str, ...]:
    """The scenario types that apply to ``scenario`` (in :class:`ScenarioType` order)."""
    ctx = TagContext(scenario)
    return tuple(str(t) for t, f in TAGGERS.items() if f(ctx))
