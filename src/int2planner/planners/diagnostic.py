"""Planners for measuring the simulator rather than driving: the expert's plan with noise.

``--planner int2planner.planners.diagnostic:JitteryLogReplay`` runs it from the command line.
"""

from __future__ import annotations

import numpy as np

from int2planner.planners.base import Planner, PlannerInitialization, PlannerInput, PoseIndex, Trajectory
from int2planner.planners.simple import LogReplayPlanner


class JitteryLogReplay(Planner):
    """The logged future with every point off by fresh N(0, ``sigma_m``) in x and y and
    N(0, ``sigma_rad``) in heading at every step: the jitter of a learned plan on top of a perfect
    one (docs/closed_loop.md, docs/benchmark.md)."""

    name = "jittery_log_replay"
    needs_oracle = True

    def __init__(self, sigma_m: float = 0.2, sigma_rad: float = 0.05, seed: int = 0) -> None:
        self.inner = LogReplayPlanner()
        self.sigma_m, self.sigma_rad = sigma_m, sigma_rad
        self.rng = np.random.default_rng(seed)

    def initialize(self, initialization: PlannerInitialization) -> None:
        self.inner.initialize(initialization)

    def compute_trajectory(self, planner_input: PlannerInput) -> Trajectory:
        poses = self.inner.compute_trajectory(planner_input).poses.copy()
        poses[:, : PoseIndex.Y + 1] += self.rng.normal(0.0, self.sigma_m, (len(poses), 2))
        poses[:, PoseIndex.HEADING] += self.rng.normal(0.0, self.sigma_rad, len(poses))
        return Trajectory(poses)
