"""The one feature path: (PlannerInitialization, PlannerInput) -> model inputs, in the ego frame at t0.

Recorded scenarios go through :func:`planner_input_from_scenario` first, so open-loop training,
open-loop evaluation and closed-loop simulation build their inputs with the same code.

Every sample is padded to the :class:`FeatureConfig` maxima with the valid elements packed first
(row ``EGO_ROW`` = 0 is the ego, its other agents follow nearest first), so a batch can be trimmed
to the largest valid count without changing any output.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from int2planner.features.columns import (
    AGENT_TYPE_COLUMN,
    LANE_KIND_COLUMN,
    MAP_TL_COLUMN,
    ROUTE_TL_COLUMN,
    AgentFeature,
    MapFeature,
    RouteFeature,
)
from int2planner.features.config import EgoIntention, FeatureConfig
from int2planner.features.intentions import (
    IntentionPoints,
    RoutePath,
    agent_intentions_in_ego_frame,
    route_intention_points,
)
from int2planner.geometry import (
    arc_length,
    interp_polyline,
    project_to_polyline,
    rotate_to_frame,
    tangent_at,
    to_frame,
    wrap_angle,
)
from int2planner.planners.base import (
    DT_S,
    PlannerInitialization,
    PlannerInput,
    planner_initialization_from_scenario,
    planner_input_from_scenario,
)
from int2planner.scenario.containers import MapData, Scenario
from int2planner.scenario.lanegraph import route_polyline
from int2planner.scenario.types import AgentState, LaneKind

EGO_ROW = 0  # the ego's row in every agent axis of the features (and of the model's tokens)
NO_LIGHT = -1  # lane without a traffic light (lookup value)


@dataclass(frozen=True)
class PlannerFeatures:
    """Model inputs of one sample (float32 unless said), ego frame at t0 (x forward, y left) [m].

    ``A`` max agents, ``Th`` history steps, ``Pm``/``Pr`` map/route polylines of ``Np`` points,
    ``Nq`` ego intention points, ``M`` agent modes.

    - ``agents``: (A, Th, len(AgentFeature)); ``agents_mask``: (A, Th) bool valid steps;
      ``agents_valid``: (A,) bool real rows; ``agent_types``: (A,) int64; ``agent_pose``: (A, 3)
      x, y, heading at t0; ``agent_index``: (A,) int64 row in the PlannerInput history, -1 padding;
    - ``map_polylines``: (Pm, Np, len(MapFeature)); ``map_mask``: (Pm, Np) bool;
    - ``route_polylines``: (Pr, Np, len(RouteFeature)); ``route_mask``: (Pr, Np) bool;
    - ``ego_intention``: (Nq, 2); ``ego_intention_valid``: (Nq,) bool;
    - ``agent_intention``: (A, M, 2) cluster points of each agent moved into the ego frame;
    - ``origin``: (3,) float64 the ego's global x, y, heading at t0 (the frame).
    """

    agents: np.ndarray
    agents_mask: np.ndarray
    agents_valid: np.ndarray
    agent_types: np.ndarray
    agent_pose: np.ndarray
    agent_index: np.ndarray
    map_polylines: np.ndarray
    map_mask: np.ndarray
    route_polylines: np.ndarray
    route_mask: np.ndarray
    ego_intention: np.ndarray
    ego_intention_valid: np.ndarray
    agent_intention: np.ndarray
    origin: np.ndarray


@dataclass(frozen=True)
class PlannerTargets:
    """Ground truth of one sample: ``future_xy`` (A, Tf, 2) float32 ego frame [m] of the feature
    rows, ``future_valid`` (A, Tf) bool."""

    future_xy: np.ndarray
    future_valid: np.ndarray


@dataclass(frozen=True)
class _MapSegments:
    """Every lane of a map cut into pieces of ``polyline_length_m`` resampled to ``Np`` points
    (global frame): ``xy``/``direction`` (S, Np, 2), ``left_width``/``right_width`` (S, Np),
    ``lane`` (S,) int64."""

    xy: np.ndarray
    direction: np.ndarray
    left_width: np.ndarray
    right_width: np.ndarray
    lane: np.ndarray


def _cut_points(length: float, piece_m: float, num_points: int) -> np.ndarray:
    """(n, Np) arc lengths of ``n`` pieces of at most ``piece_m`` covering [0, length]."""
    n = max(1, int(np.ceil(length / piece_m - 1e-6)))
    starts = np.arange(n) * piece_m
    ends = np.minimum(starts + piece_m, length)
    return starts[:, None] + (ends - starts)[:, None] * np.linspace(0.0, 1.0, num_points)[None]


def _segment_map(m: MapData, piece_m: float, num_points: int) -> _MapSegments:
    xy, direction, lw, rw, lane = [], [], [], [], []
    for i in range(m.num_lanes):
        pts = m.centerline[i]
        s = arc_length(pts)
        keep = np.ones(len(s), bool)
        keep[1:] = np.diff(s) > 1e-6
        pts, s = pts[keep], s[keep]
        left = np.linalg.norm(m.left_boundary[i][keep] - pts, axis=1)
        right = np.linalg.norm(m.right_boundary[i][keep] - pts, axis=1)
        if len(pts) < 2:  # a degenerate lane: one point, no direction
            pts, s = np.stack([pts[0], pts[0]]), np.array([0.0, 1e-6])
            left, right = np.repeat(left[:1], 2), np.repeat(right[:1], 2)
        at = _cut_points(float(s[-1]), piece_m, num_points)
        xy.append(interp_polyline(pts, s, at))
        direction.append(tangent_at(pts, s, at))
        lw.append(np.interp(at, s, left))
        rw.append(np.interp(at, s, right))
        lane.append(np.full(len(at), i, np.int64))
    return _MapSegments(
        xy=np.concatenate(xy),
        direction=np.concatenate(direction),
        left_width=np.concatenate(lw),
        right_width=np.concatenate(rw),
        lane=np.concatenate(lane),
    )


def _joined_route(m: MapData, lanes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The centrelines of ``lanes`` joined (lane changes cross over halfway, see
    :func:`int2planner.scenario.lanegraph.route_polyline`): points (P, 2), arc lengths (P,), lane of
    each point's incoming segment (P,)."""
    pts_all, owner = route_polyline(m, lanes, return_owner=True)
    if len(pts_all) < 2:
        pts_all = np.concatenate([pts_all, pts_all + 1e-3])
        owner = np.concatenate([owner, owner])
    return pts_all, arc_length(pts_all), owner


class FeatureBuilder:
    """Builds :class:`PlannerFeatures` from (PlannerInitialization, PlannerInput).

    ``intentions`` are the cluster intention points (required for the agents' queries and for the
    ego under ``ego_intention = cluster``); without them, :meth:`IntentionPoints.default` is used.
    Map segmentation is cached per map object (a closed-loop run reuses it every step).
    """

    def __init__(self, config: FeatureConfig, intentions: IntentionPoints | None = None):
        self.config = config
        if intentions is None:
            intentions = IntentionPoints.default(config.num_agent_modes, config.num_ego_intentions)
        if intentions.num_agent_modes != config.num_agent_modes:
            raise ValueError(
                f"intentions: {intentions.num_agent_modes} agent modes, "
                f"the config wants {config.num_agent_modes}"
            )
        if (
            config.ego_intention == EgoIntention.CLUSTER
            and intentions.num_ego_modes != config.num_ego_intentions
        ):
            raise ValueError(
                f"intentions: {intentions.num_ego_modes} ego modes, "
                f"the config wants {config.num_ego_intentions}"
            )
        self.intentions = intentions
        self._map_cache: dict[int, tuple[MapData, _MapSegments]] = {}

    # -- entry points ---------------------------------------------------------------------------

    def build(self, init: PlannerInitialization, planner_input: PlannerInput) -> PlannerFeatures:
        """The model inputs for one planner step."""
        cfg = self.config
        origin = planner_input.ego_pose.astype(np.float64)
        agents, agents_mask, agents_valid, types, pose, index = self._agents(planner_input, origin)
        lights = np.full(init.map.num_lanes, NO_LIGHT, np.int64)
        lights[planner_input.traffic_lights.lane_index] = planner_input.traffic_lights.states[:, 0]
        map_poly, map_mask = self._map(init.map, origin, lights)
        route_poly, route_mask, paths = self._route(init, origin, lights)
        if cfg.ego_intention == EgoIntention.CLUSTER:
            ego_int = self.intentions.ego.copy()
            ego_int_valid = np.ones(len(ego_int), bool)
        else:
            use = paths[:1] if cfg.ego_intention == EgoIntention.ROUTE_PRIMARY else paths
            ego_int, ego_int_valid = route_intention_points(
                use, cfg.intention_spacing_m, cfg.intention_range_m, cfg.num_ego_intentions
            )
            if not ego_int_valid.any():  # the route ends behind the ego: stay where it is
                ego_int_valid[0] = True
        agent_int = agent_intentions_in_ego_frame(self.intentions, types, pose)
        agent_int[~agents_valid] = 0.0
        return PlannerFeatures(
            agents=agents.astype(np.float32),
            agents_mask=agents_mask,
            agents_valid=agents_valid,
            agent_types=types,
            agent_pose=pose.astype(np.float32),
            agent_index=index,
            map_polylines=map_poly.astype(np.float32),
            map_mask=map_mask,
            route_polylines=route_poly.astype(np.float32),
            route_mask=route_mask,
            ego_intention=ego_int.astype(np.float32),
            ego_intention_valid=ego_int_valid,
            agent_intention=agent_int.astype(np.float32),
            origin=origin,
        )

    def build_from_scenario(self, scenario: Scenario, t0: int | None = None) -> PlannerFeatures:
        """The same path for a recorded scenario at step ``t0`` (default: its present)."""
        return self.build(
            planner_initialization_from_scenario(scenario), planner_input_from_scenario(scenario, t0)
        )

    def build_sample(
        self, scenario: Scenario, t0: int | None = None
    ) -> tuple[PlannerFeatures, PlannerTargets]:
        """A training sample: the features at ``t0`` and the ground truth after it."""
        features = self.build_from_scenario(scenario, t0)
        return features, self.targets(scenario, features, t0)

    def targets(self, scenario: Scenario, features: PlannerFeatures, t0: int | None = None) -> PlannerTargets:
        """Ground-truth futures of the feature rows (``future_steps`` after ``t0``, which must be
        the step ``features`` were built at) in the ego frame."""
        t0 = scenario.current_index if t0 is None else int(t0)
        tf = self.config.future_steps
        a = scenario.agents
        rows = features.agent_index
        real = rows >= 0
        xy = np.zeros((len(rows), tf, 2))
        valid = np.zeros((len(rows), tf), bool)
        hi = min(t0 + 1 + tf, a.num_steps)
        n = hi - (t0 + 1)
        if n > 0:
            xy[real, :n] = to_frame(
                a.states[rows[real], t0 + 1 : hi, AgentState.X : AgentState.Y + 1], features.origin
            )
            valid[real, :n] = a.valid[rows[real], t0 + 1 : hi]
        xy[~valid] = 0.0
        return PlannerTargets(future_xy=xy.astype(np.float32), future_valid=valid)

    # -- parts ----------------------------------------------------------------------------------

    def _agents(
        self, planner_input: PlannerInput, origin: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        cfg = self.config
        h = planner_input.history
        ego = planner_input.ego_index
        now = h.states[:, -1]
        dist = np.linalg.norm(now[:, AgentState.X : AgentState.Y + 1] - origin[:2], axis=1)
        others = h.valid[:, -1] & (dist <= cfg.agent_range_m)
        others[ego] = False
        cand = np.flatnonzero(others)
        cand = cand[np.argsort(dist[cand], kind="stable")][: cfg.max_agents - 1]
        rows = np.concatenate([[ego], cand]).astype(np.int64)
        n = len(rows)
        A, T = cfg.max_agents, cfg.history_steps
        out = np.zeros((A, T, len(AgentFeature)))
        st = h.states[rows]  # (n, T, S)
        mask = np.zeros((A, T), bool)
        mask[:n] = h.valid[rows]
        xy = to_frame(st[..., AgentState.X : AgentState.Y + 1], origin)
        rel_h = st[..., AgentState.HEADING] - origin[2]
        vel = rotate_to_frame(st[..., AgentState.VX : AgentState.VY + 1], origin[2])
        out[:n, :, AgentFeature.X] = xy[..., 0]
        out[:n, :, AgentFeature.Y] = xy[..., 1]
        out[:n, :, AgentFeature.COS_HEADING] = np.cos(rel_h)
        out[:n, :, AgentFeature.SIN_HEADING] = np.sin(rel_h)
        out[:n, :, AgentFeature.VX] = vel[..., 0]
        out[:n, :, AgentFeature.VY] = vel[..., 1]
        out[:n, :, AgentFeature.LENGTH] = h.length[rows, None]
        out[:n, :, AgentFeature.WIDTH] = h.width[rows, None]
        out[:n, :, AgentFeature.TIME] = (np.arange(T) - (T - 1)) * DT_S
        out[EGO_ROW, :, AgentFeature.IS_EGO] = 1.0
        type_cols = np.array([AGENT_TYPE_COLUMN[t] for t in sorted(AGENT_TYPE_COLUMN)])
        out[np.arange(n)[:, None], :, type_cols[h.types[rows]][:, None]] = 1.0
        out[~mask] = 0.0
        valid = np.zeros(A, bool)
        valid[:n] = True
        types = np.zeros(A, np.int64)
        types[:n] = h.types[rows]
        pose = np.zeros((A, 3))
        pose[:n, 0:2] = xy[:, -1]
        pose[:n, 2] = wrap_angle(rel_h[:, -1])
        index = np.full(A, -1, np.int64)
        index[:n] = rows
        return out, mask, valid, types, pose, index

    def _segments(self, m: MapData) -> _MapSegments:
        hit = self._map_cache.get(id(m))
        if hit is not None and hit[0] is m:
            return hit[1]
        seg = _segment_map(m, self.config.polyline_length_m, self.config.polyline_points)
        if len(self._map_cache) >= 8:
            self._map_cache.pop(next(iter(self._map_cache)))
        self._map_cache[id(m)] = (m, seg)  # holding ``m`` keeps its id from being reused
        return seg

    def _map(self, m: MapData, origin: np.ndarray, lights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        seg = self._segments(m)
        d = np.linalg.norm(seg.xy - origin[:2], axis=-1).min(axis=1)
        sel = np.flatnonzero(d <= cfg.map_range_m)
        sel = sel[np.argsort(d[sel], kind="stable")][: cfg.max_map_polylines]
        n = len(sel)
        out = np.zeros((cfg.max_map_polylines, cfg.polyline_points, len(MapFeature)))
        mask = np.zeros((cfg.max_map_polylines, cfg.polyline_points), bool)
        mask[:n] = True
        lane = seg.lane[sel]
        xy = to_frame(seg.xy[sel], origin)
        dr = rotate_to_frame(seg.direction[sel], origin[2])
        out[:n, :, MapFeature.X] = xy[..., 0]
        out[:n, :, MapFeature.Y] = xy[..., 1]
        out[:n, :, MapFeature.DIR_X] = dr[..., 0]
        out[:n, :, MapFeature.DIR_Y] = dr[..., 1]
        out[:n, :, MapFeature.LEFT_WIDTH] = seg.left_width[sel]
        out[:n, :, MapFeature.RIGHT_WIDTH] = seg.right_width[sel]
        limit = m.speed_limit[lane].astype(np.float64)
        known = np.isfinite(limit)
        out[:n, :, MapFeature.SPEED_LIMIT] = np.where(known, limit, 0.0)[:, None]
        out[:n, :, MapFeature.HAS_SPEED_LIMIT] = known[:, None]
        kind_cols = np.array([LANE_KIND_COLUMN[k] for k in sorted(LANE_KIND_COLUMN)])
        out[np.arange(n), :, kind_cols[m.kind[lane]]] = 1.0
        tl_cols = np.array([MapFeature.NO_TRAFFIC_LIGHT] + [MAP_TL_COLUMN[s] for s in sorted(MAP_TL_COLUMN)])
        out[np.arange(n), :, tl_cols[lights[lane] + 1]] = 1.0  # NO_LIGHT = -1 -> column 0
        return out, mask

    def _route(
        self, init: PlannerInitialization, origin: np.ndarray, lights: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, list[RoutePath]]:
        cfg = self.config
        m = init.map
        routes = [np.asarray(init.route.primary)] + [
            np.asarray(init.route.secondary[i]) for i in range(len(init.route.secondary))
        ]
        routes = [r for r in routes if len(r)]
        paths: list[RoutePath] = []
        tl_cols = np.array(
            [RouteFeature.NO_TRAFFIC_LIGHT] + [ROUTE_TL_COLUMN[s] for s in sorted(ROUTE_TL_COLUMN)]
        )
        out = np.zeros((cfg.max_route_polylines, cfg.polyline_points, len(RouteFeature)))
        mask = np.zeros((cfg.max_route_polylines, cfg.polyline_points), bool)
        k = 0
        for r_i, lanes in enumerate(routes):
            pts, s, owner = _joined_route(m, lanes)
            s0, _ = project_to_polyline(pts, s, origin[:2])
            paths.append(RoutePath(points=to_frame(pts, origin), s=s, s0=s0))
            if k >= cfg.max_route_polylines:
                continue
            lo, hi = max(0.0, s0 - cfg.route_back_m), min(float(s[-1]), s0 + cfg.route_ahead_m)
            if hi <= lo:
                continue
            at = lo + _cut_points(hi - lo, cfg.polyline_length_m, cfg.polyline_points)
            at = at[: cfg.max_route_polylines - k]
            n = len(at)
            xy = to_frame(interp_polyline(pts, s, at), origin)
            dr = rotate_to_frame(tangent_at(pts, s, at), origin[2])
            lane = owner[np.clip(np.searchsorted(s, at, side="right"), 0, len(s) - 1)]
            blk = out[k : k + n]
            blk[..., RouteFeature.X] = xy[..., 0]
            blk[..., RouteFeature.Y] = xy[..., 1]
            blk[..., RouteFeature.DIR_X] = dr[..., 0]
            blk[..., RouteFeature.DIR_Y] = dr[..., 1]
            blk[..., RouteFeature.IS_PRIMARY] = float(r_i == 0)
            blk[..., RouteFeature.ARC_LENGTH] = at - s0
            limit = m.speed_limit[lane].astype(np.float64)
            known = np.isfinite(limit)
            blk[..., RouteFeature.SPEED_LIMIT] = np.where(known, limit, 0.0)
            blk[..., RouteFeature.HAS_SPEED_LIMIT] = known
            blk[..., RouteFeature.IS_CONNECTOR] = m.kind[lane] == LaneKind.CONNECTOR
            ii, jj = np.meshgrid(np.arange(n), np.arange(cfg.polyline_points), indexing="ij")
            blk[ii, jj, tl_cols[lights[lane] + 1]] = 1.0
            mask[k : k + n] = True
            k += n
        return out, mask, paths


__all__ = ["EGO_ROW", "FeatureBuilder", "PlannerFeatures", "PlannerTargets"]
