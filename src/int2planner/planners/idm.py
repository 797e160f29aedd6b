"""IDM along the route centreline, stopping for the lead agent on the path and for red lights."""

from __future__ import annotations

import numpy as np

from int2planner.dynamics import VehicleParams
from int2planner.planners.base import Planner, PlannerInitialization, PlannerInput, Trajectory
from int2planner.planners.common import (
    IDMParams,
    RoutePath,
    ego_kinematics,
    idm_rollout,
    lanes_path,
    path_obstacles,
    red_light_stops,
    route_lane_sequence,
    speed_limit_at,
)
from int2planner.scenario.lanegraph import LaneGraph

PLAN_STEPS = 80


class IDMPlanner(Planner):
    """Follows the primary route's centreline with the Intelligent Driver Model.

    The desired speed is the speed limit of the lane the ego is on; obstacles are the agents
    overlapping the ego's corridor along the path now (moving at constant speed along it) and
    the stop lines of route lanes with a red light. The plan is the IDM rollout placed on the
    centreline (from the ego's projection onto it).
    """

    name = "idm"
    needs_route = True

    def __init__(
        self,
        params: IDMParams | None = None,
        vehicle: VehicleParams | None = None,
        steps: int = PLAN_STEPS,
    ):
        self.params = params or IDMParams()
        self.vehicle = vehicle or VehicleParams()
        self.steps = steps
        self._init: PlannerInitialization | None = None
        self._graph: LaneGraph | None = None
        self._cache: tuple[tuple[int, ...], RoutePath] | None = None

    def initialize(self, initialization: PlannerInitialization) -> None:
        self._init = initialization
        self._graph = LaneGraph(initialization.map)
        self._cache = None

    def _route_path(self, pose: np.ndarray, speed: float) -> RoutePath:
        assert self._graph is not None and self._init is not None
        lanes = route_lane_sequence(
            self._graph, self._init.route, pose[:2], float(pose[2]), 60.0 + speed * 10.0
        )
        key = tuple(lanes)
        if self._cache is None or self._cache[0] != key:
            self._cache = (key, lanes_path(self._init.map, lanes))
        return self._cache[1]

    def compute_trajectory(self, planner_input: PlannerInput) -> Trajectory:
        if self._init is None:
            raise RuntimeError("idm: compute_trajectory() before initialize()")
        pose, speed, _ = ego_kinematics(planner_input)
        rp = self._route_path(pose, speed)
        s_ego = float(rp.path.project(pose[:2])[0][0])
        h, e = planner_input.history, planner_input.ego_index
        length, width = float(h.length[e]), float(h.width[e])
        obs_s, obs_v = path_obstacles(rp.path, s_ego, planner_input, length, width)
        stops = red_light_stops(rp, s_ego, speed, planner_input, length)
        obs_s = np.concatenate([obs_s, stops])
        obs_v = np.concatenate([obs_v, np.zeros(len(stops))])
        v_target = speed_limit_at(self._init.map, rp, np.array([s_ego]))
        s, _ = idm_rollout(
            np.array([s_ego]), np.array([speed]), v_target, obs_s[None], obs_v[None], self.steps, self.params
        )
        return Trajectory(rp.path.interpolate(s[0]))
