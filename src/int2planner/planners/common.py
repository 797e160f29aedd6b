"""Shared pieces of the rule-based planners: paths along the route, leads and red lights on a
path, a batched IDM and the ego's bicycle state from a :class:`PlannerInput`.

Arc length ``s`` [m] is measured along a :class:`Path`; an obstacle on a path is given by the
ego-centre arc length at which the ego's front would touch it ("contact s") and its speed along
the path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from int2planner.dynamics import VehicleParams, state_from_kinematics
from int2planner.geometry import wrap_angle
from int2planner.planners.base import DT_S, PlannerInput, PoseIndex
from int2planner.scenario.containers import MapData, Route
from int2planner.scenario.lanegraph import LaneGraph, nearest_lanes
from int2planner.scenario.types import AgentState, TrafficLightState

DEFAULT_SPEED_LIMIT = 13.89  # [m/s] (50 km/h) where the map does not know the limit


@dataclass(frozen=True)
class Path:
    """A polyline with arc length: ``xy`` (P, 2) [m], ``s`` (P,) [m] from 0, ``heading`` (P,)
    [rad] at the vertices (mean direction of the adjacent segments), P >= 2."""

    xy: np.ndarray
    s: np.ndarray
    heading: np.ndarray

    @staticmethod
    def from_points(xy: np.ndarray) -> Path:
        xy = np.asarray(xy, float)
        keep = np.ones(len(xy), bool)
        keep[1:] = np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-6
        xy = xy[keep]
        if len(xy) < 2:
            raise ValueError(f"path: {len(xy)} distinct points, expected at least 2")
        seg = np.diff(xy, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        u = seg / seg_len[:, None]
        vert = np.zeros_like(xy)
        vert[:-1] += u
        vert[1:] += u
        vert = np.where(np.linalg.norm(vert, axis=1, keepdims=True) < 1e-9, np.r_[u, u[-1:]], vert)
        s = np.concatenate([[0.0], np.cumsum(seg_len)])
        return Path(xy=xy, s=s, heading=np.arctan2(vert[:, 1], vert[:, 0]))

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def interpolate(self, s: np.ndarray) -> np.ndarray:
        """(..., 3) poses x, y, heading at arc lengths ``s`` (...); beyond the ends the path is
        extended straight along its end headings."""
        s = np.asarray(s, float)
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.s) - 2)
        s0, s1 = self.s[i], self.s[i + 1]
        u = (s - s0) / (s1 - s0)
        inside = np.clip(u, 0.0, 1.0)
        xy = self.xy[i] + inside[..., None] * (self.xy[i + 1] - self.xy[i])
        h = self.heading[i] + inside * wrap_angle(self.heading[i + 1] - self.heading[i])
        before = s < 0.0
        after = s > self.length
        ext = np.where(before, s, np.where(after, s - self.length, 0.0))
        h = np.where(before, self.heading[0], np.where(after, self.heading[-1], h))
        base = np.where(before[..., None], self.xy[0], np.where(after[..., None], self.xy[-1], xy))
        out = np.empty((*s.shape, 3))
        out[..., PoseIndex.X] = base[..., 0] + ext * np.cos(h)
        out[..., PoseIndex.Y] = base[..., 1] + ext * np.sin(h)
        out[..., PoseIndex.HEADING] = wrap_angle(h)
        return out

    def project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length (K,) [m] and signed lateral offset (K,) [m, left positive] of points (K, 2)
        on the nearest segment (the end segments extend past the ends)."""
        xy = np.atleast_2d(np.asarray(xy, float))
        a = self.xy[:-1]
        d = self.xy[1:] - a
        seg_len = self.s[1:] - self.s[:-1]
        rel = xy[:, None, :] - a[None]  # (K, P - 1, 2)
        u = np.einsum("kpj,pj->kp", rel, d) / (seg_len**2)[None]
        uc = np.clip(u, 0.0, 1.0)
        if len(seg_len) == 1:
            uc = u
        else:
            uc[:, 0] = np.minimum(u[:, 0], 1.0)
            uc[:, -1] = np.maximum(u[:, -1], 0.0)
        foot = a[None] + uc[..., None] * d[None]
        dist = np.linalg.norm(xy[:, None] - foot, axis=-1)
        j = np.argmin(dist, axis=1)
        k = np.arange(len(xy))
        dj = d[j] / seg_len[j, None]
        r = xy - foot[k, j]
        lateral = dj[:, 0] * r[:, 1] - dj[:, 1] * r[:, 0]
        return self.s[j] + uc[k, j] * seg_len[j], lateral

    def offset(self, lateral_m: float) -> Path:
        """The path shifted sideways by ``lateral_m`` [m] (left positive)."""
        n = np.stack([-np.sin(self.heading), np.cos(self.heading)], axis=1)
        return Path.from_points(self.xy + lateral_m * n)


@dataclass(frozen=True)
class RoutePath:
    """A drivable path along lanes: the :class:`Path` and, per lane, its index and start arc length."""

    path: Path
    lanes: np.ndarray  # (R,) lane indices
    lane_start_s: np.ndarray  # (R,) [m]


def lanes_path(m: MapData, lanes: list[int]) -> RoutePath:
    """The centreline path through ``lanes``; a step to a neighbour that is not a successor (a
    lane change) leaves the first lane at its middle and joins the second at its middle."""
    pts: list[np.ndarray] = []
    starts: list[float] = []
    total = 0.0
    prev_end: np.ndarray | None = None
    for k, lane in enumerate(lanes):
        c = m.centerline[int(lane)]
        nxt = int(lanes[k + 1]) if k + 1 < len(lanes) else None
        if k > 0 and int(lane) not in set(m.successors[int(lanes[k - 1])].tolist()):
            c = c[len(c) // 2 :] if len(c) > 2 else c[1:]
        if nxt is not None and nxt not in set(m.successors[int(lane)].tolist()):
            c = c[: max(len(c) // 2, 1) + 1] if len(c) > 2 else c[:1]
        if prev_end is not None:
            total += float(np.linalg.norm(c[0] - prev_end))
        starts.append(total)
        total += float(np.sum(np.linalg.norm(np.diff(c, axis=0), axis=1)))
        pts.append(c)
        prev_end = c[-1]
    return RoutePath(Path.from_points(np.concatenate(pts)), np.asarray(lanes, np.int64), np.asarray(starts))


def route_lane_sequence(
    graph: LaneGraph, route: Route, xy: np.ndarray, heading: float, min_length_m: float
) -> list[int]:
    """Lanes to drive: from the route lane nearest the ego (matching its heading) along the
    primary route (after it), extended forward to ``min_length_m`` past the route's end."""
    m = graph.map
    primary = [int(x) for x in route.primary]
    cand, _ = nearest_lanes(m, xy, heading, candidates=np.asarray(primary))
    k = primary.index(int(cand[0])) if len(cand) else 0
    lanes = primary[k:]
    total = float(np.sum(m.lane_length[lanes]))
    if total < min_length_m:
        ext = graph.forward(lanes[-1], min_length_m - total + float(m.lane_length[lanes[-1]]))
        lanes = lanes + [x for x in ext[1:] if x not in lanes]
    return lanes


def speed_limit_at(m: MapData, rp: RoutePath, s: np.ndarray) -> np.ndarray:
    """(K,) speed limits [m/s] of the path lanes at arc lengths ``s`` (K,)."""
    i = np.clip(np.searchsorted(rp.lane_start_s, s, side="right") - 1, 0, len(rp.lanes) - 1)
    lim = m.speed_limit[rp.lanes[i]].astype(float)
    return np.where(np.isfinite(lim) & (lim > 0), lim, DEFAULT_SPEED_LIMIT)


def ego_kinematics(planner_input: PlannerInput) -> tuple[np.ndarray, float, float]:
    """The ego's pose (3,), speed along its heading [m/s] (>= 0) and yaw rate [rad/s] now."""
    h = planner_input.history
    e, t = planner_input.ego_index, planner_input.present
    st = h.states[e, t]
    pose = st[[AgentState.X, AgentState.Y, AgentState.HEADING]].astype(float)
    speed = max(
        0.0,
        float(
            st[AgentState.VX] * np.cos(st[AgentState.HEADING])
            + st[AgentState.VY] * np.sin(st[AgentState.HEADING])
        ),
    )
    yaw_rate = 0.0
    if t > 0 and h.valid[e, t - 1]:
        yaw_rate = float(wrap_angle(st[AgentState.HEADING] - h.states[e, t - 1, AgentState.HEADING]) / DT_S)
    return pose, speed, yaw_rate


def ego_accel(planner_input: PlannerInput) -> float:
    """The ego's acceleration over the last step [m/s^2] (0 without one): the closed loop's
    tracker limits the jerk from it, so the proposals are simulated from it too."""
    h, e, t = planner_input.history, planner_input.ego_index, planner_input.present
    if t < 1 or not h.valid[e, t - 1]:
        return 0.0
    v = np.hypot(h.states[e, t - 1 :, AgentState.VX], h.states[e, t - 1 :, AgentState.VY])
    return float((v[1] - v[0]) / DT_S)


def ego_bicycle_state(planner_input: PlannerInput, params: VehicleParams) -> np.ndarray:
    """(1, 5) bicycle state of the ego now (steering angle from its yaw rate)."""
    pose, speed, yaw_rate = ego_kinematics(planner_input)
    return state_from_kinematics(pose[0], pose[1], pose[2], speed, yaw_rate, params)


def path_obstacles(
    path: Path,
    s_ego: float,
    planner_input: PlannerInput,
    ego_length: float,
    ego_width: float,
    lateral_margin_m: float = 0.3,
    max_ahead_m: float = 200.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Agents whose boxes overlap the ego's swept corridor along ``path`` ahead of the ego, now.

    Returns contact s (K,) [m] (ego-centre arc length at which the ego's front touches the
    agent's box) and speed along the path (K,) [m/s] (>= 0: oncoming agents count as stopped).
    """
    h = planner_input.history
    t = planner_input.present
    others = np.flatnonzero(h.valid[:, t] & (np.arange(h.num_agents) != planner_input.ego_index))
    if len(others) == 0:
        return np.zeros(0), np.zeros(0)
    st = h.states[others, t]
    s_a, lat = path.project(st[:, [AgentState.X, AgentState.Y]])
    path_h = path.interpolate(s_a)[:, PoseIndex.HEADING]
    dh = wrap_angle(st[:, AgentState.HEADING] - path_h)
    half_l = 0.5 * h.length[others].astype(float)
    half_w = 0.5 * h.width[others].astype(float)
    lat_extent = np.abs(half_l * np.sin(dh)) + np.abs(half_w * np.cos(dh))
    lon_extent = np.abs(half_l * np.cos(dh)) + np.abs(half_w * np.sin(dh))
    on_path = np.abs(lat) <= lat_extent + 0.5 * ego_width + lateral_margin_m
    ahead = (s_a > s_ego) & (s_a - s_ego < max_ahead_m)
    keep = on_path & ahead
    tangent_h = path_h[keep]
    v_along = st[keep, AgentState.VX] * np.cos(tangent_h) + st[keep, AgentState.VY] * np.sin(tangent_h)
    contact = s_a[keep] - lon_extent[keep] - 0.5 * ego_length
    return contact, np.maximum(v_along, 0.0)


def red_light_stops(
    rp: RoutePath,
    s_ego: float,
    speed: float,
    planner_input: PlannerInput,
    ego_length: float,
    comfortable_decel: float = 3.0,
) -> np.ndarray:
    """Contact s (K,) [m] of stop lines (lane starts) of path lanes with a red light ahead of the
    ego's front; a yellow light counts when the ego can still stop at ``comfortable_decel``."""
    tl = planner_input.traffic_lights
    if len(tl.lane_index) == 0:
        return np.zeros(0)
    state = dict(zip(tl.lane_index.tolist(), tl.states[:, -1].tolist()))
    front = s_ego + 0.5 * ego_length
    out = []
    for lane, s0 in zip(rp.lanes.tolist(), rp.lane_start_s.tolist()):
        light = state.get(lane)
        if light is None or s0 < front - 0.5:
            continue
        stop_dist = speed * speed / (2.0 * comfortable_decel)
        if light == TrafficLightState.RED or (light == TrafficLightState.YELLOW and stop_dist <= s0 - front):
            out.append(s0 - 0.5 * ego_length)
    return np.asarray(out, float)


@dataclass(frozen=True)
class IDMParams:
    """Intelligent Driver Model (PDM-Closed's settings). Units: m/s^2, s, m."""

    accel_max: float = 1.5
    decel_comfort: float = 3.0
    headway_s: float = 1.5
    min_gap_m: float = 1.0
    exponent: float = 4.0
    decel_max: float = 6.0  # the hardest braking the rollout may use

    def __post_init__(self) -> None:
        for name in ("accel_max", "decel_comfort", "headway_s", "exponent", "decel_max"):
            if getattr(self, name) <= 0:
                raise ValueError(f"IDMParams.{name}: {getattr(self, name)}, must be > 0")


def idm_rollout(
    s0: np.ndarray,
    v0: np.ndarray,
    v_target: np.ndarray,
    obs_s: np.ndarray,
    obs_v: np.ndarray,
    steps: int,
    params: IDMParams = IDMParams(),
    dt: float = DT_S,
) -> tuple[np.ndarray, np.ndarray]:
    """Batched IDM along paths: arc lengths (B, steps) [m] and speeds (B, steps) [m/s] at 0.1 s,
    0.2 s, ... from ``s0``, ``v0`` (B,) with desired speeds ``v_target`` (B,) behind obstacles
    with contact s ``obs_s`` (B, K) moving at ``obs_v`` (B, K) (constant velocity; +inf = none).
    """
    p = params
    s = np.asarray(s0, float).copy()
    v = np.asarray(v0, float).copy()
    vt = np.maximum(np.asarray(v_target, float), 0.1)
    b = len(s)
    obs_s = np.asarray(obs_s, float).reshape(b, -1)
    obs_v = np.asarray(obs_v, float).reshape(b, -1)
    out_s = np.empty((b, steps))
    out_v = np.empty((b, steps))
    sqrt_ab = 2.0 * np.sqrt(p.accel_max * p.decel_comfort)
    for k in range(steps):
        t = k * dt
        if obs_s.shape[1]:
            gaps = obs_s + obs_v * t - s[:, None]
            j = np.argmin(gaps, axis=1)
            gap = gaps[np.arange(b), j]
            v_lead = obs_v[np.arange(b), j]
        else:
            gap = np.full(b, np.inf)
            v_lead = np.zeros(b)
        free = 1.0 - (v / vt) ** p.exponent
        s_star = p.min_gap_m + np.maximum(0.0, v * p.headway_s + v * (v - v_lead) / sqrt_ab)
        finite = np.isfinite(gap)
        interact = np.where(finite, (s_star / np.maximum(np.where(finite, gap, 1.0), 0.1)) ** 2, 0.0)
        a = np.clip(p.accel_max * (free - interact), -p.decel_max, p.accel_max)
        v_new = np.maximum(v + a * dt, 0.0)
        s = s + 0.5 * (v + v_new) * dt
        v = v_new
        out_s[:, k] = s
        out_v[:, k] = v
    return out_s, out_v
