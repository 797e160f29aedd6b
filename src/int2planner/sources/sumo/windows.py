"""Cutting scenario windows out of a recorded SUMO run.

A window is (ego, first step): any vehicle of ``WindowSpec.ego_types`` that is valid over the
whole window and on a drivable lane at t0 can be the ego, so one run yields many scenarios. Other
agents are kept if they come within ``agent_radius_m`` of the ego at any step of the window.

Closed-loop windows (``generate --horizon-s 15``) are built so that the logged ego is an expert
that nuPlan's metrics can score as they score nuPlan's human drivers (docs/benchmark.md, "The
expert's score on every network type"): the ego is a passenger car by default (every planner
drives a passenger car's box; ``generate --ego-types`` opens buses and trucks), and a window in
which the logged ego's box overlaps another agent's box from t0 on is dropped
(``WindowSpec.collision_free``): SUMO does not check vehicles' boxes against pedestrians on
crossings and walking areas, nor every pair of boxes in junctions and sublanes, so its log can
hold a contact that a real log cannot. Training windows (8 s) keep every vehicle type and every
window, as before.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from int2planner.errors import InputError
from int2planner.geometry import box_corners, boxes_overlap
from int2planner.scenario.containers import AgentTracks, Route, Scenario, SimRestart, TrafficLights
from int2planner.scenario.lanegraph import LaneGraph, nearest_lanes, ragged_int
from int2planner.scenario.tags import tag_scenario
from int2planner.scenario.types import AgentState, AgentType, LaneKind
from int2planner.sources.sumo.network import NetworkInfo
from int2planner.sources.sumo.recorder import Recording

EGO_TYPES = (AgentType.CAR, AgentType.BUS, AgentType.TRUCK)  # every type that can be an ego
CLOSED_LOOP_EGO_TYPES = (AgentType.CAR,)  # the default of closed-loop windows


def parse_ego_types(text: str) -> tuple[int, ...]:
    """``generate --ego-types`` (comma-separated: car, bus, truck) as :class:`AgentType` values."""
    names = {t.name.lower(): int(t) for t in EGO_TYPES}
    out = []
    for word in (w.strip().lower() for w in text.split(",")):
        if word not in names:
            expected = ", ".join(names)
            raise InputError(f"--ego-types {text}: unknown type {word!r}, expected some of {expected}")
        if names[word] not in out:
            out.append(names[word])
    if not out:
        raise InputError(f"--ego-types {text}: no type given")
    return tuple(sorted(out))


@dataclass(frozen=True)
class WindowSpec:
    history_steps: int = 20  # 2 s before t0 (21 states with t0)
    future_steps: int = 80  # 8 s (training) or 150 (15 s, closed loop)
    stride_steps: int = 10  # candidate windows every 1 s of an ego's life
    agent_radius_m: float = 80.0
    light_radius_m: float = 150.0
    secondary_length_m: float = 300.0
    ego_types: tuple[int, ...] = tuple(int(t) for t in EGO_TYPES)  # AgentType values
    collision_free: bool = False  # drop windows whose logged ego touches another box from t0 on

    @property
    def num_steps(self) -> int:
        return self.history_steps + 1 + self.future_steps


def candidate_windows(rec: Recording, net: NetworkInfo, spec: WindowSpec) -> np.ndarray:
    """(W, 2) int (agent row, first step) of every window an ego could have, in a fixed order."""
    t_len = spec.num_steps
    steps = rec.valid.shape[1]
    if steps < t_len:
        return np.zeros((0, 2), np.int64)
    rows = np.flatnonzero(np.isin(rec.types, np.asarray(spec.ego_types)))
    rows = np.array([r for r in rows if rec.routes[r]], np.int64)
    if rows.size == 0:
        return np.zeros((0, 2), np.int64)
    v = rec.valid[rows].astype(np.int32)
    csum = np.concatenate([np.zeros((len(rows), 1), np.int32), np.cumsum(v, axis=1)], axis=1)
    starts = np.arange(0, steps - t_len + 1, spec.stride_steps)
    full = (csum[:, starts + t_len] - csum[:, starts]) == t_len  # (R, S)
    lane_t0 = rec.lane[rows][:, starts + spec.history_steps]
    drivable = np.isin(net.map.kind, [LaneKind.LANE, LaneKind.CONNECTOR])
    on_lane = (lane_t0 >= 0) & drivable[np.maximum(lane_t0, 0)]
    r_idx, s_idx = np.nonzero(full & on_lane)
    return np.stack([rows[r_idx], starts[s_idx]], axis=1)


def logged_ego_collides(
    states: np.ndarray, valid: np.ndarray, length: np.ndarray, width: np.ndarray, t0: int
) -> bool:
    """Whether the box of agent 0 (the ego) overlaps another agent's box at a valid step from
    ``t0`` on: ``states`` (N, T, S) box centres, ``valid`` (N, T), sizes (N,) [m]."""
    if states.shape[0] < 2:
        return False
    s = states[:, t0:]
    ego = box_corners(s[0, :, : AgentState.Y + 1], s[0, :, AgentState.HEADING], length[0], width[0])
    others = box_corners(
        s[1:, :, : AgentState.Y + 1], s[1:, :, AgentState.HEADING], length[1:, None], width[1:, None]
    )
    near = np.linalg.norm(s[1:, :, : AgentState.Y + 1] - s[:1, :, : AgentState.Y + 1], axis=-1)
    reach = 0.5 * (np.hypot(length[0], width[0]) + np.hypot(length[1:], width[1:]))[:, None]
    close = valid[1:, t0:] & (near <= reach)
    if not close.any():
        return False
    n, f = np.nonzero(close)
    return bool(boxes_overlap(ego[f], others[n, f]).any())


def _driven_lanes(lanes: np.ndarray) -> list[int]:
    """Lanes in the order driven; loops from sublane oscillation (A, B, A) are cut back."""
    seq: list[int] = []
    for lane in lanes.tolist():
        if lane < 0:
            continue
        if lane in seq:
            del seq[seq.index(lane) + 1 :]
        else:
            seq.append(lane)
    return seq


def _follow_route_edges(net: NetworkInfo, start: int, edges: tuple[str, ...]) -> list[int]:
    """Extend a lane sequence from ``start`` along the remaining route ``edges``: through
    connectors to a lane of each next edge, changing lanes on the current edge when needed."""
    m = net.map
    seq = [start]
    cur = start
    while m.kind[cur] == LaneKind.CONNECTOR:  # leave the junction first
        nxt = [int(s) for s in m.successors[cur]]
        if not nxt:
            return seq
        cur = nxt[0]
        seq.append(cur)
    edge = net.lane_edge[cur]
    if edge not in edges:
        return seq
    pos = edges.index(edge)
    for target_edge in edges[pos + 1 :]:
        targets = set(net.edge_lanes.get(target_edge, []))
        if not targets:
            break
        found = None
        for lane in _lane_and_neighbors(m, cur):
            path = _through_junction(m, lane, targets)
            if path:
                found = (lane, path)
                break
        if found is None:
            break
        lane, path = found
        if lane != cur:
            seq.append(lane)
        seq.extend(path)
        cur = path[-1]
    return seq


def _lane_and_neighbors(m, lane: int) -> list[int]:
    out = [lane]
    left, right = int(m.left_neighbor[lane]), int(m.right_neighbor[lane])
    while left >= 0 or right >= 0:
        for nb in (left, right):
            if nb >= 0:
                out.append(nb)
        left = int(m.left_neighbor[left]) if left >= 0 else -1
        right = int(m.right_neighbor[right]) if right >= 0 else -1
    return out


def _through_junction(m, lane: int, targets: set[int], depth: int = 4) -> list[int]:
    """Connectors from ``lane`` to a lane in ``targets`` (the target included), or []."""
    stack = [(lane, [])]
    while stack:
        cur, path = stack.pop()
        for s in m.successors[cur].tolist():
            if s in targets:
                return [*path, s]
            if m.kind[s] == LaneKind.CONNECTOR and len(path) < depth:
                stack.append((s, [*path, s]))
    return []


class WindowBuilder:
    """Builds :class:`Scenario` objects from windows of one recording."""

    def __init__(self, rec: Recording, net: NetworkInfo, spec: WindowSpec, source: str, run_tag: str):
        self.rec = rec
        self.net = net
        self.spec = spec
        self.source = source
        self.run_tag = run_tag
        self.graph = LaneGraph(net.map)
        m = net.map
        self._lane_start = m.centerline.values[m.centerline.offsets[:-1]]
        self._drivable = np.isin(m.kind, [LaneKind.LANE, LaneKind.CONNECTOR])

    def split_of(self, row: int) -> str:
        """Deterministic split per ego vehicle: about 10% go to ``val``."""
        h = zlib.crc32(f"{self.run_tag}/{self.rec.ids[row]}".encode())
        return "val" if h % 10 == 0 else "train"

    def build(self, row: int, start: int) -> Scenario | None:
        rec, spec, m = self.rec, self.spec, self.net.map
        t_len = spec.num_steps
        c = spec.history_steps
        win = slice(start, start + t_len)
        ego_xy = rec.states[row, win, :2]
        xy = rec.states[:, win, :2]
        valid = rec.valid[:, win]
        d = np.linalg.norm(xy - ego_xy[None], axis=-1)
        near = (valid & (d < spec.agent_radius_m)).any(axis=1)
        near[row] = False
        others = np.flatnonzero(near)
        d0 = np.where(valid[others, c], d[others, c], np.inf)
        others = others[np.argsort(d0, kind="stable")]
        rows = np.concatenate([[row], others])
        states = rec.states[rows, win].copy()
        v = valid[rows]
        states[~v] = 0.0
        if spec.collision_free and logged_ego_collides(states, v, rec.length[rows], rec.width[rows], c):
            return None
        agents = AgentTracks(
            ids=np.array([rec.ids[r] for r in rows]),
            types=rec.types[rows],
            length=rec.length[rows],
            width=rec.width[rows],
            states=states,
            valid=v.copy(),
        )
        route = self._route(row, start)
        if route is None:
            return None
        lights = self._lights(ego_xy[c], win)
        restart = None
        if start in rec.saved_states:
            restart = SimRestart(sim_time_s=rec.begin_s + start * 0.1, state_xml_gz=rec.saved_states[start])
        sid = f"{self.run_tag}_{rec.ids[row]}_{start:05d}"
        scenario = Scenario(
            scenario_id=sid,
            source=self.source,
            map=m,
            agents=agents,
            ego_index=0,
            current_index=c,
            route=route,
            traffic_lights=lights,
            restart=restart,
        )
        types = tag_scenario(scenario)
        return Scenario(**{**scenario.__dict__, "types": types})

    def _route(self, row: int, start: int) -> Route | None:
        rec, spec, m = self.rec, self.spec, self.net.map
        t0 = start + spec.history_steps
        driven = _driven_lanes(rec.lane[row, t0 : start + spec.num_steps])
        driven = [lane for lane in driven if self._drivable[lane]]
        if not driven:
            return None
        driven = self._with_lane_under_centre(driven, rec.states[row, t0, :2])
        edges = rec.routes[row]
        tail = _follow_route_edges(self.net, driven[-1], edges)
        primary = driven + [lane for lane in tail[1:] if lane not in driven]
        goal_edge = edges[-1]
        goals = self.net.edge_lanes.get(goal_edge, [])
        if goals:
            dest = m.centerline[goals[0]][-1]
        else:
            dest = m.centerline[primary[-1]][-1]
            goals = [primary[-1]]
        secondary = self.graph.secondary_routes(primary, goals, max_length_m=spec.secondary_length_m)
        return Route(
            primary=np.asarray(primary, np.int32),
            secondary=ragged_int(secondary),
            destination=np.asarray(dest, np.float64),
        )

    def _with_lane_under_centre(self, driven: list[int], centre: np.ndarray) -> list[int]:
        """SUMO reports the lane of the front bumper; a long vehicle whose front has entered the
        next lane still has its centre on the previous one, which then starts the route."""
        m = self.net.map
        first = driven[0]
        _, d = nearest_lanes(m, centre, candidates=np.array([first]))
        half_width = float(np.linalg.norm(m.left_boundary[first][0] - m.right_boundary[first][0])) / 2
        preds = [int(p) for p in m.predecessors[first] if self._drivable[p]]
        if not preds or (len(d) and d[0] <= half_width):
            return driven
        lanes, dp = nearest_lanes(m, centre, candidates=np.array(preds))
        if len(dp) and (not len(d) or dp[0] < d[0]):
            return [int(lanes[0]), *driven]
        return driven

    def _lights(self, ego_xy: np.ndarray, win: slice) -> TrafficLights:
        rec = self.rec
        if len(rec.tl_lanes) == 0:
            return TrafficLights.empty(self.spec.num_steps)
        d = np.linalg.norm(self._lane_start[rec.tl_lanes] - ego_xy, axis=1)
        keep = d < self.spec.light_radius_m
        return TrafficLights(lane_index=rec.tl_lanes[keep], states=rec.tl_states[keep, win].copy())
