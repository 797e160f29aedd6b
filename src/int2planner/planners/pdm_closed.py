"""PDM-Closed (Dauner et al., "Parting with Misconceptions about Learning-based Vehicle Motion
Planning", CoRL 2023): IDM proposals along the route centreline, simulated and scored.

Each step:

1. centreline: Dijkstra over the route's lanes (primary and secondary) from the ego's lane to the
   primary route's last lane, extended forward;
2. 15 proposals: lateral offsets (0, -1, +1 m) x IDM target speeds (1.0 .. 0.2 of the speed limit),
   each an IDM rollout along its offset path behind the agents on it and red-light stop lines;
3. other agents forecast at constant velocity;
4. each proposal tracked with the LQR tracker + kinematic bicycle for 4 s, from the ego's present
   acceleration (the closed loop's tracker limits the jerk from it), and scored: multipliers
   (no at-fault collision, drivable area, driving direction, making progress) times the weighted
   mean of progress (5), time-to-collision (5) and comfort (2). The drivable area is the metric's
   own (lane polygons united with junction areas), checked at every step with a 0.1 m margin
   below the metric's 0.3 m; if every proposal leaves it, the least-violating ones stay in the
   running. TTC and at-fault collisions use the metrics' notion of ahead / behind (angle from
   the rear axle) and the TTC metric's tracks (also those alongside while between lanes or in
   a junction); comfort is the metric's own function;
5. the best proposal's reference (the poses its simulation tracked, 8 s) is the plan, so the
   closed loop's tracker executes it as it was scored, unless its first at-fault collision is
   <= 2 s ahead: then an emergency brake along the centreline.

Ties go to the earlier proposal: the centreline first, faster first.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from int2planner.dynamics import EgoStateIndex as E
from int2planner.dynamics import LQRTracker, VehicleParams, state_from_kinematics, track
from int2planner.geometry import box_corners, boxes_overlap, relative_angle
from int2planner.metrics.closed_loop.comfort import (  # one definition of nuPlan's comfort
    ComfortBounds,
    kinematic_accelerations,
    signals_from_states,
    within_bounds,
)
from int2planner.metrics.closed_loop.episode import REAR_AXLE_TO_CENTER_FRACTION as _REAR_AXLE_FRACTION
from int2planner.metrics.closed_loop.mapgeom import map_geometry
from int2planner.metrics.closed_loop.ttc import AHEAD_ANGLE_RAD as _AHEAD_ANGLE_RAD
from int2planner.metrics.closed_loop.ttc import BEHIND_ANGLE_RAD as _BEHIND_ANGLE_RAD
from int2planner.planners.base import DT_S, Planner, PlannerInitialization, PlannerInput, Trajectory
from int2planner.planners.common import (
    IDMParams,
    Path,
    RoutePath,
    ego_accel,
    ego_kinematics,
    idm_rollout,
    lanes_path,
    path_obstacles,
    red_light_stops,
    route_lane_sequence,
    speed_limit_at,
)
from int2planner.scenario.lanegraph import LaneGraph, nearest_lanes
from int2planner.scenario.types import AgentState, AgentType


@dataclass(frozen=True)
class PDMConfig:
    """PDM-Closed settings (the paper's values). Units: m, s, m/s."""

    lateral_offsets_m: tuple[float, ...] = (0.0, -1.0, 1.0)
    speed_fractions: tuple[float, ...] = (1.0, 0.8, 0.6, 0.4, 0.2)
    proposal_steps: int = 40  # 4 s simulated and scored
    plan_steps: int = 80  # 8 s returned
    idm: IDMParams = field(default_factory=IDMParams)
    emergency_horizon_s: float = 2.0
    ttc_threshold_s: float = 0.95
    ttc_probe_s: tuple[float, ...] = (0.3, 0.6, 0.9)
    progress_ratio_min: float = 0.2
    progress_min_m: float = 1.0  # below this best progress every proposal gets full progress
    # corners this far outside the drivable area fail a proposal (the metric fails at 0.3 m; the
    # margin absorbs the tracker's drift from the simulated proposal)
    drivable_tolerance_m: float = 0.2
    drivable_every_steps: int = 1  # corners checked at every simulated step (the metric: every frame)
    single_lane_half_width_m: float = 1.75
    weights: tuple[float, float, float] = (5.0, 5.0, 2.0)  # progress, TTC, comfort
    comfort: ComfortBounds = field(default_factory=ComfortBounds)
    agent_radius_m: float = 60.0  # agents considered: within this plus 4 s of ego travel
    # the plan returned: the chosen proposal's reference poses, which the closed loop's tracker
    # then follows exactly as the proposal was simulated (True), or the simulated states
    # themselves (False: the tracker then follows a lagged copy of them, braking later than scored)
    return_reference: bool = True

    def __post_init__(self) -> None:
        if self.proposal_steps > self.plan_steps:
            raise ValueError(
                f"PDMConfig.proposal_steps {self.proposal_steps} > plan_steps {self.plan_steps}; "
                "the scored horizon must fit in the plan"
            )
        if not self.lateral_offsets_m or not self.speed_fractions:
            raise ValueError("PDMConfig: lateral_offsets_m and speed_fractions must not be empty")


@dataclass(frozen=True)
class ProposalScores:
    """Per-proposal scoring results, (P,) each."""

    score: np.ndarray
    multiplier: np.ndarray
    progress_m: np.ndarray
    first_at_fault_s: np.ndarray  # time of the first at-fault collision [s], inf if none


_CLIP_MARGIN_M = 2.0  # the drivable area is clipped to the corners' bounding box plus this
_START_TIE_M = 0.5  # a primary-route lane this close to the nearest route lane starts the centreline
_DRIVABLE_SLACK_M = 0.05  # when every proposal leaves the drivable area: those this close to the best


def _start_lane(cand: np.ndarray, dist: np.ndarray, primary: np.ndarray) -> int:
    """The lane the centreline starts on: the nearest route lane, except that a primary-route lane
    within ``_START_TIE_M`` of it wins. Where connectors branch they overlap, and the nearest one
    may be a secondary route's turn, whose shortest way back to the primary route's end can be a
    loop (a U-turn) that leaves the route."""
    near = dist <= dist[0] + _START_TIE_M
    on_primary = near & np.isin(cand, primary)
    return int(cand[np.argmax(on_primary)] if on_primary.any() else cand[0])


def _corners(boxes: np.ndarray) -> np.ndarray:
    """(..., 4, 2) corners of boxes (..., 5): x, y, heading, half length, half width [m, rad]."""
    return box_corners(boxes[..., :2], boxes[..., 2], 2.0 * boxes[..., 3], 2.0 * boxes[..., 4])


class PDMClosedPlanner(Planner):
    """PDM-Closed behind the planner interface (see the module docstring)."""

    name = "pdm_closed"
    needs_route = True

    def __init__(self, config: PDMConfig | None = None, vehicle: VehicleParams | None = None):
        self.config = config or PDMConfig()
        self.vehicle = vehicle or VehicleParams()
        self.tracker = LQRTracker(self.vehicle)
        self._init: PlannerInitialization | None = None
        self._graph: LaneGraph | None = None
        self._cache: tuple[tuple[int, ...], RoutePath, list[Path]] | None = None
        self.last_scores: ProposalScores | None = None
        self.last_best: int = -1
        self.last_emergency: bool = False
        self.last_outside_m: np.ndarray = np.zeros(0)
        self.last_parts: dict[str, np.ndarray] = {}  # each scoring term per proposal (P,)
        self._area: shapely.Geometry | None = None
        self._junctions: shapely.Geometry | None = None
        self._accel0 = 0.0

    def initialize(self, initialization: PlannerInitialization) -> None:
        self._init = initialization
        self._graph = LaneGraph(initialization.map)
        self._cache = None
        # the drivable-area metric's own geometry (lane polygons united with junction areas)
        geom = map_geometry(initialization.map)
        self._area = geom.drivable_area
        self._junctions = geom.junctions
        shapely.prepare(self._junctions)

    # -- centreline -----------------------------------------------------------------------------
    def reference_line(self, pose: np.ndarray, speed: float) -> RoutePath:
        """The route centreline the proposals follow from the ego's ``pose`` (3,) at ``speed``
        [m/s]: lanes from the ego's route lane to the primary route's end, extended forward
        (Int2Planner* constrains its plans to it too)."""
        return self._centreline(pose, speed)[0]

    def _centreline(self, pose: np.ndarray, speed: float) -> tuple[RoutePath, list[Path]]:
        assert self._graph is not None and self._init is not None
        m, route = self._init.map, self._init.route
        route_lanes = np.unique(np.concatenate([route.primary, route.secondary.values]).astype(np.int64))
        cand, dist = nearest_lanes(m, pose[:2], float(pose[2]), candidates=route_lanes)
        min_len = 60.0 + speed * self.config.plan_steps * DT_S * 1.5
        lanes: list[int] = []
        if len(cand):
            cost = np.full(m.num_lanes, 1e6)
            cost[route_lanes] = np.maximum(m.lane_length[route_lanes], 0.1)
            lanes = self._graph.shortest_path(
                _start_lane(cand, dist, route.primary), [int(route.primary[-1])], lane_cost=cost
            )
        if not lanes:
            lanes = route_lane_sequence(self._graph, route, pose[:2], float(pose[2]), min_len)
        total = float(np.sum(m.lane_length[lanes]))
        if total < min_len:
            ext = self._graph.forward(lanes[-1], min_len - total + float(m.lane_length[lanes[-1]]))
            lanes = lanes + [x for x in ext[1:] if x not in lanes]
        key = tuple(lanes)
        if self._cache is None or self._cache[0] != key:
            rp = lanes_path(m, lanes)
            paths = [rp.path if o == 0.0 else rp.path.offset(o) for o in self.config.lateral_offsets_m]
            self._cache = (key, rp, paths)
        return self._cache[1], self._cache[2]

    # -- main -------------------------------------------------------------------------------------
    def compute_trajectory(self, planner_input: PlannerInput) -> Trajectory:
        if self._init is None:
            raise RuntimeError("pdm_closed: compute_trajectory() before initialize()")
        cfg = self.config
        pose, speed, yaw_rate = ego_kinematics(planner_input)
        h, e = planner_input.history, planner_input.ego_index
        ego_len, ego_wid = float(h.length[e]), float(h.width[e])
        state0 = state_from_kinematics(pose[0], pose[1], pose[2], speed, yaw_rate, self.vehicle)
        rp, paths = self._centreline(pose, speed)
        centre = rp.path
        s_ego_c = float(centre.project(pose[:2])[0][0])
        stops_c = red_light_stops(rp, s_ego_c, speed, planner_input, ego_len)
        v_limit = float(speed_limit_at(self._init.map, rp, np.array([s_ego_c]))[0])

        n_off, n_spd = len(paths), len(cfg.speed_fractions)
        p_total = n_off * n_spd
        s0 = np.empty(p_total)
        v_target = np.empty(p_total)
        obstacles: list[tuple[np.ndarray, np.ndarray]] = []
        path_of = np.repeat(np.arange(n_off), n_spd)
        for i, path in enumerate(paths):
            s_e = float(path.project(pose[:2])[0][0])
            obs_s, obs_v = path_obstacles(path, s_e, planner_input, ego_len, ego_wid)
            if len(stops_c):
                stop_pts = centre.interpolate(stops_c + 0.5 * ego_len)[:, :2]
                obs_s = np.concatenate([obs_s, path.project(stop_pts)[0] - 0.5 * ego_len])
                obs_v = np.concatenate([obs_v, np.zeros(len(stops_c))])
            for j, frac in enumerate(cfg.speed_fractions):
                k = i * n_spd + j
                s0[k] = s_e
                v_target[k] = frac * v_limit
                obstacles.append((obs_s, obs_v))
        k_max = max(1, max(len(o[0]) for o in obstacles))
        obs_s_b = np.full((p_total, k_max), np.inf)
        obs_v_b = np.zeros((p_total, k_max))
        for k, (o_s, o_v) in enumerate(obstacles):
            obs_s_b[k, : len(o_s)] = o_s
            obs_v_b[k, : len(o_v)] = o_v
        s_roll, _ = idm_rollout(
            s0, np.full(p_total, speed), v_target, obs_s_b, obs_v_b, cfg.plan_steps, cfg.idm
        )
        refs = np.stack([paths[path_of[k]].interpolate(s_roll[k]) for k in range(p_total)])  # (P, 80, 3)
        accel0 = ego_accel(planner_input)
        self._accel0 = accel0
        states = track(
            np.repeat(state0, p_total, 0),
            refs,
            cfg.plan_steps,
            self.vehicle,
            self.tracker,
            accel0=np.full(p_total, accel0),
        )  # (P, 80, 5), jerk-limited from the present acceleration, as the closed loop executes it

        scores = self._score(
            states[:, : cfg.proposal_steps], state0, planner_input, centre, s_ego_c, ego_len, ego_wid
        )
        best = int(np.argmax(scores.score))
        self.last_scores, self.last_best = scores, best
        self.last_emergency = bool(scores.first_at_fault_s[best] <= cfg.emergency_horizon_s)
        if self.last_emergency:
            return Trajectory(self._emergency_brake(state0, centre, s_ego_c, speed))
        if cfg.return_reference:
            return Trajectory(refs[best])
        out = states[best]
        return Trajectory(np.stack([out[:, E.X], out[:, E.Y], out[:, E.HEADING]], axis=1))

    def _emergency_brake(self, state0: np.ndarray, centre: Path, s_ego: float, speed: float) -> np.ndarray:
        """(80, 3) poses braking at the vehicle's maximum deceleration along the centreline."""
        t = (np.arange(self.config.plan_steps) + 1) * DT_S
        decel = -self.vehicle.max_decel
        t_stop = speed / decel if speed > 0 else 0.0
        tc = np.minimum(t, t_stop)
        s = s_ego + speed * tc - 0.5 * decel * tc * tc
        ref = centre.interpolate(s)[None]
        if self.config.return_reference:
            return ref[0]
        st = track(
            state0, ref, self.config.plan_steps, self.vehicle, self.tracker, accel0=np.array([self._accel0])
        )[0]
        return np.stack([st[:, E.X], st[:, E.Y], st[:, E.HEADING]], axis=1)

    # -- scoring ------------------------------------------------------------------------------------
    def _agents(
        self, planner_input: PlannerInput, pose: np.ndarray, radius: float, steps: int
    ) -> dict[str, np.ndarray]:
        """Other agents near the ego now, forecast at constant velocity: boxes (N, steps + 1, 5)
        from the present, their types (N,) and speeds (N,)."""
        h, t = planner_input.history, planner_input.present
        idx = np.flatnonzero(h.valid[:, t] & (np.arange(h.num_agents) != planner_input.ego_index))
        st = h.states[idx, t]
        near = np.linalg.norm(st[:, [AgentState.X, AgentState.Y]] - pose[:2], axis=1) <= radius
        idx, st = idx[near], st[near]
        tt = np.arange(steps + 1) * DT_S
        boxes = np.empty((len(idx), steps + 1, 5))
        boxes[..., 0] = st[:, None, AgentState.X] + st[:, None, AgentState.VX] * tt
        boxes[..., 1] = st[:, None, AgentState.Y] + st[:, None, AgentState.VY] * tt
        boxes[..., 2] = st[:, None, AgentState.HEADING]
        boxes[..., 3] = 0.5 * h.length[idx, None]
        boxes[..., 4] = 0.5 * h.width[idx, None]
        speed = np.hypot(st[:, AgentState.VX], st[:, AgentState.VY])
        return {
            "boxes": boxes,
            "types": h.types[idx],
            "speed": speed,
            "vel": st[:, [AgentState.VX, AgentState.VY]],
        }

    def _score(
        self,
        states: np.ndarray,
        state0: np.ndarray,
        planner_input: PlannerInput,
        centre: Path,
        s_ego: float,
        ego_len: float,
        ego_wid: float,
    ) -> ProposalScores:
        cfg = self.config
        p, t, _ = states.shape
        full = np.concatenate(
            [np.repeat(state0[:, None], p, 0), states], axis=1
        )  # (P, T + 1, 5), row 0 = now
        radius = cfg.agent_radius_m + float(np.max(full[:, :, E.SPEED])) * t * DT_S
        ag = self._agents(planner_input, state0[0, :2], radius, t)
        ego_box = np.empty((p, t + 1, 5))
        ego_box[..., 0], ego_box[..., 1], ego_box[..., 2] = (
            full[..., E.X],
            full[..., E.Y],
            full[..., E.HEADING],
        )
        ego_box[..., 3], ego_box[..., 4] = 0.5 * ego_len, 0.5 * ego_wid
        s_c, lat_c = centre.project(full[..., :2].reshape(-1, 2))
        s_c, lat_c = s_c.reshape(p, t + 1), lat_c.reshape(p, t + 1)

        multiplier = np.ones(p)
        collision = np.ones(p)
        first_fault = np.full(p, np.inf)
        ttc_ok = np.ones(p, bool)
        n = ag["boxes"].shape[0]
        if n:
            agent_c = _corners(ag["boxes"].transpose(1, 0, 2))[None]  # (1, T + 1, N, 4, 2)
            hit = boxes_overlap(_corners(ego_box)[:, :, None], agent_c)  # (P, T + 1, N)
            already = hit[:, 0]  # overlapping now: not this proposal's fault
            hit = hit[:, 1:] & ~already[:, None]
            # at fault: ego moving and (agent stopped, front collision, or lateral while not in one lane)
            rel = ag["boxes"][None, :, 1:, :2].transpose(0, 2, 1, 3) - full[:, 1:, None, :2]  # (P, T, N, 2)
            hd = full[:, 1:, E.HEADING][..., None]
            x_rel = rel[..., 0] * np.cos(hd) + rel[..., 1] * np.sin(hd)
            ego_moving = full[:, 1:, E.SPEED][..., None] > 0.05
            agent_stopped = (ag["speed"] < 0.05)[None, None]
            front = x_rel > 0.5 * ego_len
            # ahead / behind as the metrics measure it: the angle between the ego's heading and the
            # direction from its rear axle to the agent's centre
            axle = full[:, 1:, :2] - _REAR_AXLE_FRACTION * ego_len * np.stack(
                [np.cos(full[:, 1:, E.HEADING]), np.sin(full[:, 1:, E.HEADING])], axis=-1
            )
            ang = relative_angle(axle[:, :, None], hd, ag["boxes"][None, :, 1:, :2].transpose(0, 2, 1, 3))
            rear = ang > _BEHIND_ANGLE_RAD
            multi_lane = (np.abs(lat_c[:, 1:]) > cfg.single_lane_half_width_m - 0.5 * ego_wid)[..., None]
            fault = hit & ego_moving & (agent_stopped | front | (~rear & multi_lane))
            # the TTC metric's tracks: ahead (< 30 deg), or not behind (<= 150 deg) while the ego is
            # between lanes or in a junction
            junction = shapely.contains_xy(self._junctions, full[:, 1:, E.X], full[:, 1:, E.Y])[..., None]
            ttc_relevant = (ang < _AHEAD_ANGLE_RAD) | ((multi_lane | junction) & ~rear)
            any_fault = fault.any(axis=1)  # (P, N)
            types = ag["types"]
            is_obj = types == AgentType.STATIC
            n_obj = any_fault[:, is_obj].sum(axis=1)
            n_other = any_fault[:, ~is_obj].sum(axis=1)
            collision = np.where(n_other > 0, 0.0, np.maximum(0.0, 1.0 - n_obj / 2.0))
            multiplier *= collision
            step_fault = fault.any(axis=2)  # (P, T)
            first_fault = np.where(step_fault.any(axis=1), (np.argmax(step_fault, axis=1) + 1) * DT_S, np.inf)
            # time to collision: ego and agents projected ahead at constant velocity
            for dt_probe in cfg.ttc_probe_s:
                if dt_probe >= cfg.ttc_threshold_s:
                    continue
                fwd = ego_box[:, 1:].copy()
                fwd[..., 0] += np.cos(fwd[..., 2]) * full[:, 1:, E.SPEED] * dt_probe
                fwd[..., 1] += np.sin(fwd[..., 2]) * full[:, 1:, E.SPEED] * dt_probe
                ab = ag["boxes"][:, 1:].copy()
                ab[..., 0] += ag["vel"][:, None, 0] * dt_probe
                ab[..., 1] += ag["vel"][:, None, 1] * dt_probe
                probe = boxes_overlap(
                    _corners(fwd)[:, :, None], _corners(ab.transpose(1, 0, 2))[None]
                )  # (P, T, N)
                ttc_hit = probe & ~hit & ~already[:, None] & ttc_relevant & ego_moving
                ttc_ok &= ~ttc_hit.any(axis=(1, 2))
        drivable = self._drivable(ego_box)
        multiplier *= drivable
        # driving direction: distance driven backwards along the centreline within 1 s
        ds = np.diff(s_c, axis=1)
        win = min(10, ds.shape[1])
        kernel = np.ones(win)
        back = np.array([-np.min(np.convolve(row, kernel, mode="valid")) for row in ds])
        direction = np.where(back > 6.0, 0.0, np.where(back > 2.0, 0.5, 1.0))
        multiplier *= direction
        progress = s_c[:, -1] - s_c[:, 0]
        ok = multiplier > 0
        best_progress = float(np.max(progress[ok])) if ok.any() else 0.0
        if best_progress >= cfg.progress_min_m:
            ratio = np.clip(progress / best_progress, 0.0, 1.0)
            multiplier *= np.where(ratio >= cfg.progress_ratio_min, 1.0, 0.0)
        else:
            ratio = np.ones(p)
        comfort = self._comfortable(full)
        self.last_parts = {
            "collision": collision,
            "drivable": drivable,
            "direction": direction,
            "progress_ratio": ratio,
            "ttc": ttc_ok.astype(float),
            "comfort": comfort,
        }
        w = np.asarray(cfg.weights)
        weighted = (w[0] * ratio + w[1] * ttc_ok + w[2] * comfort) / w.sum()
        return ProposalScores(multiplier * weighted, multiplier, progress, first_fault)

    def _drivable(self, ego_box: np.ndarray) -> np.ndarray:
        """(P,) 1 where no corner of the ego, at any simulated step, is ``drivable_tolerance_m`` or
        more outside the metric's drivable area (:func:`~int2planner.metrics.closed_loop.mapgeom.
        map_geometry`: the union of the drivable lane polygons and the junction areas). The
        present (row 0) is excluded: no proposal can change it. Sets ``last_outside_m`` (P,), each
        proposal's largest corner distance outside [m]."""
        outside = self._outside_m(ego_box[:, 1 :: self.config.drivable_every_steps])
        self.last_outside_m = outside
        ok = outside < self.config.drivable_tolerance_m
        if not ok.any():  # all fail: keep the least-violating ones in the running, not proposal 0
            ok = outside <= outside.min() + _DRIVABLE_SLACK_M
        return ok.astype(float)

    def outside_drivable_m(self, boxes: np.ndarray) -> np.ndarray:
        """(P,) largest distance [m] of a corner of ``boxes`` (P, T, 5) outside the metric's
        drivable area (after :meth:`initialize`; see :meth:`_outside_m`)."""
        return self._outside_m(boxes)

    def _outside_m(self, boxes: np.ndarray) -> np.ndarray:
        """(P,) largest distance [m] of a corner of ``boxes`` (P, T, 5) outside the drivable area
        (exact up to ``_CLIP_MARGIN_M``: the area is clipped around the corners first, which keeps
        the distance queries local and cheap)."""
        assert self._area is not None
        pts = _corners(boxes).reshape(-1, 2)
        lo, hi = pts.min(axis=0) - _CLIP_MARGIN_M, pts.max(axis=0) + _CLIP_MARGIN_M
        local = shapely.clip_by_rect(self._area, lo[0], lo[1], hi[0], hi[1])
        dist = np.zeros(len(pts))
        if local.is_empty:
            dist[:] = _CLIP_MARGIN_M
        else:
            shapely.prepare(local)
            out = ~shapely.contains_xy(local, pts[:, 0], pts[:, 1])
            if out.any():
                dist[out] = np.minimum(shapely.distance(local, shapely.points(pts[out])), _CLIP_MARGIN_M)
        return dist.reshape(boxes.shape[0], -1).max(axis=1)

    def _comfortable(self, full: np.ndarray) -> np.ndarray:
        """(P,) 1 where the simulated motion meets nuPlan's comfort bounds, computed by the metric's
        own functions (so the scorer cannot drift from the metric it optimises)."""
        heading, speed = full[..., E.HEADING], full[..., E.SPEED]
        signals = signals_from_states(heading, kinematic_accelerations(heading, speed, DT_S), DT_S)
        ok = np.logical_and.reduce(list(within_bounds(signals, self.config.comfort).values()))
        return ok.astype(float)
