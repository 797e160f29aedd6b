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
from int2planner.features.mapcache import IdentityCache, MapIndex, RouteSet, cut_points
from int2planner.geometry import interp_polyline, rotate_to_frame, to_frame, wrap_angle
from int2planner.planners.base import (
    DT_S,
    PlannerInitialization,
    PlannerInput,
    planner_initialization_from_scenario,
    planner_input_from_scenario,
)
from int2planner.scenario.containers import MapData, Route, Scenario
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


class FeatureBuilder:
    """Builds :class:`PlannerFeatures` from (PlannerInitialization, PlannerInput).

    ``intentions`` are the cluster intention points (required for the agents' queries and for the
    ego under ``ego_intention = cluster``); without them, :meth:`IntentionPoints.default` is used.
    What depends only on the map or the route is computed once and cached on the identity of the
    map and route objects (:mod:`int2planner.features.mapcache`): the map's pieces and a KD-tree
    of them, each route's joined polyline. A closed-loop run reuses them every step; a new
    initialisation (another map or route object) gets its own entry. Map and route containers are
    frozen: arrays changed in place inside one would not be seen.
    """

    MAP_CACHE_SIZE = 8
    ROUTE_CACHE_SIZE = 16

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
        self._map_cache: IdentityCache[MapIndex] = IdentityCache(self.MAP_CACHE_SIZE)
        self._route_cache: IdentityCache[RouteSet] = IdentityCache(self.ROUTE_CACHE_SIZE)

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

    def _map_index(self, m: MapData) -> MapIndex:
        cfg = self.config
        return self._map_cache.get(
            (m,), lambda: MapIndex.build(m, cfg.polyline_length_m, cfg.polyline_points)
        )

    def _route_set(self, m: MapData, route: Route) -> RouteSet:
        """The joined polylines of the route's non-empty lane sequences, primary first."""

        def make() -> RouteSet:
            seqs = [route.primary] + [route.secondary[i] for i in range(len(route.secondary))]
            return RouteSet.build(m, seqs)

        return self._route_cache.get((m, route), make)

    def _map(self, m: MapData, origin: np.ndarray, lights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        index = self._map_index(m)
        seg = index.segments
        sel, d = index.within(origin[:2], cfg.map_range_m)  # ascending: ties keep the lane order
        sel = sel[np.argsort(d, kind="stable")][: cfg.max_map_polylines]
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
        paths: list[RoutePath] = []
        tl_cols = np.array(
            [RouteFeature.NO_TRAFFIC_LIGHT] + [ROUTE_TL_COLUMN[s] for s in sorted(ROUTE_TL_COLUMN)]
        )
        out = np.zeros((cfg.max_route_polylines, cfg.polyline_points, len(RouteFeature)))
        mask = np.zeros((cfg.max_route_polylines, cfg.polyline_points), bool)
        k = 0
        routes = self._route_set(m, init.route)
        s0_all = routes.project(origin[:2])
        local = routes.points_in(origin)
        for r_i, geo in enumerate(routes.routes):
            pts, s, owner = geo.points, geo.s, geo.owner
            s0 = float(s0_all[r_i])
            paths.append(RoutePath(points=local[r_i], s=s, s0=s0))
            if k >= cfg.max_route_polylines:
                continue
            lo, hi = max(0.0, s0 - cfg.route_back_m), min(float(s[-1]), s0 + cfg.route_ahead_m)
            if hi <= lo:
                continue
            at = lo + cut_points(hi - lo, cfg.polyline_length_m, cfg.polyline_points)
            at = at[: cfg.max_route_polylines - k]
            n = len(at)
            xy = to_frame(interp_polyline(pts, s, at), origin)
            dr = rotate_to_frame(geo.tangent_at(at), origin[2])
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
            blk[np.arange(n)[:, None], np.arange(cfg.polyline_points)[None], tl_cols[lights[lane] + 1]] = 1.0
            mask[k : k + n] = True
            k += n
        return out, mask, paths


__all__ = ["EGO_ROW", "FeatureBuilder", "PlannerFeatures", "PlannerTargets"]
