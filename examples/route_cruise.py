"""A user's planner: drive along the primary route's centreline at the present speed."""

import numpy as np
import shapely

from int2planner.planners.base import Planner, Trajectory
from int2planner.scenario.types import AgentState


class RouteCruise(Planner):
    name = "route_cruise"
    needs_route = True

    def initialize(self, initialization):
        m = initialization.map
        lanes = [m.centerline[int(i)] for i in initialization.route.primary]
        self.path = shapely.LineString(np.concatenate(lanes))

    def compute_trajectory(self, planner_input):
        ego = planner_input.history.states[planner_input.ego_index, planner_input.present]
        s0 = self.path.project(shapely.Point(ego[AgentState.X], ego[AgentState.Y]))
        speed = np.hypot(ego[AgentState.VX], ego[AgentState.VY])
        s = s0 + speed * 0.1 * np.arange(1, 81)  # 8 s at 10 Hz
        xy = shapely.get_coordinates(shapely.line_interpolate_point(self.path, s))
        ahead = shapely.get_coordinates(shapely.line_interpolate_point(self.path, s + 0.5))
        heading = np.arctan2(ahead[:, 1] - xy[:, 1], ahead[:, 0] - xy[:, 0])
        return Trajectory(np.column_stack([xy, heading]))
