"""The simplest baselines: log replay (the expert) and constant velocity."""

from __future__ import annotations

import numpy as np

from int2planner.planners.base import (
    DT_S,
    OracleInitialization,
    Planner,
    PlannerInitialization,
    PlannerInput,
    PoseIndex,
    Trajectory,
)
from int2planner.planners.common import ego_kinematics
from int2planner.scenario.types import AgentState

PLAN_STEPS = 80  # 8 s at 10 Hz


class LogReplayPlanner(Planner):
    """Replays the logged ego future (the expert). Needs an :class:`OracleInitialization`; past
    the end of the log the last logged velocity is extrapolated."""

    name = "log_replay"
    needs_oracle = True

    def __init__(self, steps: int = PLAN_STEPS):
        self.steps = steps
        self._oracle: OracleInitialization | None = None

    def initialize(self, initialization: PlannerInitialization) -> None:
        if not isinstance(initialization, OracleInitialization):
            raise TypeError("log_replay: initialize() needs an OracleInitialization (the logged ego states)")
        self._oracle = initialization

    def compute_trajectory(self, planner_input: PlannerInput) -> Trajectory:
        if self._oracle is None:
            raise RuntimeError("log_replay: compute_trajectory() before initialize()")
        log = self._oracle.expert_states
        now = round((planner_input.time_s - self._oracle.expert_start_s) / DT_S)
        idx = now + 1 + np.arange(self.steps)
        last = len(log) - 1
        rows = log[np.minimum(idx, last)]
        poses = rows[:, [AgentState.X, AgentState.Y, AgentState.HEADING]].astype(float)
        beyond = np.maximum(idx - last, 0) * DT_S  # seconds past the end of the log
        poses[:, PoseIndex.X] += beyond * log[last, AgentState.VX]
        poses[:, PoseIndex.Y] += beyond * log[last, AgentState.VY]
        return Trajectory(poses)


class ConstantVelocityPlanner(Planner):
    """Extrapolates the ego's present velocity vector; the heading stays the present heading."""

    name = "constant_velocity"

    def __init__(self, steps: int = PLAN_STEPS):
        self.steps = steps

    def initialize(self, initialization: PlannerInitialization) -> None:
        pass

    def compute_trajectory(self, planner_input: PlannerInput) -> Trajectory:
        pose, _, _ = ego_kinematics(planner_input)
        st = planner_input.history.states[planner_input.ego_index, planner_input.present]
        t = (np.arange(self.steps) + 1) * DT_S
        poses = np.empty((self.steps, 3))
        poses[:, PoseIndex.X] = pose[0] + st[AgentState.VX] * t
        poses[:, PoseIndex.Y] = pose[1] + st[AgentState.VY] * t
        poses[:, PoseIndex.HEADING] = pose[2]
        return Trajectory(poses)
