"""Hand-made scenarios for the model tests: a small map built with the containers, no SUMO.

Map (metres): two parallel eastbound lanes (y = 0 and y = 3.5, x in [0, 100]); from the end of
lane 0 a left-turn connector (quarter circle, radius 30, centre (100, 30)) into a northbound lane
(x = 130); a straight connector continuing east; a crosswalk at x = 60. The ego drives the
primary route lane 0 -> left turn -> north at 12 m/s; the secondary route is the parallel lane.
"""

from __future__ import annotations

import numpy as np

from int2planner.geometry import arc_length, interp_polyline, tangent_at
from int2planner.scenario.containers import AgentTracks, MapData, Ragged, Route, Scenario, TrafficLights
from int2planner.scenario.types import AgentType, LaneKind, TrafficLightState

LANE_WIDTH = 3.5


def _line(a: tuple[float, float], b: tuple[float, float], step: float = 5.0) -> np.ndarray:
    n = max(2, int(np.ceil(np.hypot(b[0] - a[0], b[1] - a[1]) / step)) + 1)
    return np.linspace(a, b, n)


def _arc(centre: tuple[float, float], radius: float, a0: float, a1: float, n: int = 16) -> np.ndarray:
    t = np.linspace(a0, a1, n)
    return np.stack([centre[0] + radius * np.cos(t), centre[1] + radius * np.sin(t)], axis=1)


def _boundaries(center: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.gradient(center, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    normal = np.stack([-d[:, 1], d[:, 0]], axis=1)
    return center + normal * LANE_WIDTH / 2, center - normal * LANE_WIDTH / 2


def make_map(map_id: str = "synthetic") -> MapData:
    lanes = [
        ("east0", _line((0, 0), (100, 0)), LaneKind.LANE),
        ("east1", _line((0, 3.5), (100, 3.5)), LaneKind.LANE),
        ("turn", _arc((100, 30), 30.0, -np.pi / 2, 0.0), LaneKind.CONNECTOR),
        ("north", _line((130, 30), (130, 160)), LaneKind.LANE),
        ("straight", _line((100, 0), (200, 0)), LaneKind.CONNECTOR),
        ("crosswalk", _line((60, -5), (60, 8), 2.0), LaneKind.CROSSWALK),
    ]
    centers = [c for _, c, _ in lanes]
    bounds = [_boundaries(c) for c in centers]
    succ = [[2, 4], [], [3], [], [], []]
    pred = [[], [], [0], [2], [0], []]
    return MapData(
        map_id=map_id,
        lane_ids=np.array([n for n, _, _ in lanes]),
        centerline=Ragged.from_list(centers, np.float64, 2),
        left_boundary=Ragged.from_list([b[0] for b in bounds], np.float64, 2),
        right_boundary=Ragged.from_list([b[1] for b in bounds], np.float64, 2),
        kind=np.array([k for _, _, k in lanes], np.int8),
        speed_limit=np.array([13.9, 13.9, 8.0, 13.9, np.nan, np.nan], np.float32),
        successors=Ragged.from_list([np.array(s, np.int32) for s in succ], np.int32),
        predecessors=Ragged.from_list([np.array(s, np.int32) for s in pred], np.int32),
        left_neighbor=np.array([1, -1, -1, -1, -1, -1], np.int32),
        right_neighbor=np.array([-1, 0, -1, -1, -1, -1], np.int32),
    )


def _follow(points: np.ndarray, s_start: float, speed: float, steps: int) -> np.ndarray:
    """(steps, 5) states moving along ``points`` at ``speed`` from arc length ``s_start``."""
    s = arc_length(points)
    at = np.clip(s_start + speed * 0.1 * np.arange(steps), 0, s[-1])
    xy = interp_polyline(points, s, at)
    tan = tangent_at(points, s, at)
    heading = np.arctan2(tan[:, 1], tan[:, 0])
    moving = (at < s[-1]).astype(float) * speed
    return np.concatenate([xy, heading[:, None], tan * moving[:, None]], axis=1)


def make_scenario(
    scenario_id: str = "synthetic-0", steps: int = 101, current_index: int = 20, seed: int = 0
) -> Scenario:
    """Ego + a lead car + a car on the parallel lane + a pedestrian + a static barrier."""
    rng = np.random.default_rng(seed)
    m = make_map()
    primary_pts = np.concatenate([m.centerline[0], m.centerline[2][1:], m.centerline[3][1:]])
    jitter = rng.uniform(-2, 2)
    ego = _follow(primary_pts, 20.0 + jitter, 12.0, steps)
    lead = _follow(primary_pts, 55.0 + jitter, 9.0, steps)
    side = _follow(m.centerline[1], 15.0, 11.0 + rng.uniform(-1, 1), steps)
    walker = _follow(m.centerline[5], 1.0, 1.3, steps)
    barrier = np.tile([[80.0, -2.5, 0.0, 0.0, 0.0]], (steps, 1))
    states = np.stack([ego, lead, side, walker, barrier])
    valid = np.ones(states.shape[:2], bool)
    valid[2, :5] = False  # the side car appears after the start of the log
    states[~valid] = 0.0
    agents = AgentTracks(
        ids=np.array(["ego", "lead", "side", "walker", "barrier"]),
        types=np.array(
            [AgentType.CAR, AgentType.CAR, AgentType.BUS, AgentType.PEDESTRIAN, AgentType.STATIC], np.int8
        ),
        length=np.array([4.8, 4.5, 12.0, 0.5, 1.0], np.float32),
        width=np.array([2.0, 1.9, 2.5, 0.5, 0.5], np.float32),
        states=states,
        valid=valid,
    )
    lights = TrafficLights(
        lane_index=np.array([2, 4], np.int32),
        states=np.full((2, steps), TrafficLightState.GREEN, np.int8),
    )
    route = Route(
        primary=np.array([0, 2, 3], np.int32),
        secondary=Ragged.from_list([np.array([1], np.int32)], np.int32),
        destination=np.array([130.0, 160.0]),
    )
    sc = Scenario(
        scenario_id=scenario_id,
        source="synthetic",
        map=m,
        agents=agents,
        ego_index=0,
        current_index=current_index,
        route=route,
        traffic_lights=lights,
    )
    sc.validate()
    return sc
