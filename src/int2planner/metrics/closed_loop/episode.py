"""What the closed-loop metrics see of one simulated episode."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from int2planner.scenario.containers import NUM_STATE, AgentTracks, MapData
from int2planner.scenario.types import AgentState

DT_S = 0.1


@dataclass(frozen=True)
class EpisodeLog:
    """One closed-loop episode over ``F`` frames at ``dt`` (frame 0 is the scenario's t0).

    - ``ego``: (F, S) simulated ego box centre x, y [m], heading [rad], vx, vy [m/s]
      (columns :class:`AgentState`);
    - ``ego_length``, ``ego_width``: ego box size [m];
    - ``agents``: :class:`AgentTracks` of the other agents over the same ``F`` frames;
    - ``expert``: (E, S) the logged ego from t0 (E >= 2), the reference for progress;
    - ``route``: (R,) int lane indices of the expert's route (the scenario's primary route);
    - ``map``: the scenario's :class:`MapData`.
    """

    ego: np.ndarray
    ego_length: float
    ego_width: float
    agents: AgentTracks
    expert: np.ndarray
    route: np.ndarray
    map: MapData
    dt: float = DT_S

    def __post_init__(self) -> None:
        f = self.ego.shape[0] if isinstance(self.ego, np.ndarray) else -1
        if not isinstance(self.ego, np.ndarray) or self.ego.ndim != 2 or self.ego.shape[1] != NUM_STATE:
            raise ValueError(
                f"episode.ego: shape {getattr(self.ego, 'shape', None)}, expected (F, {NUM_STATE})"
            )
        if f < 2:
            raise ValueError(f"episode.ego: {f} frames, expected at least 2")
        if self.agents.num_steps != f:
            raise ValueError(f"episode.agents: {self.agents.num_steps} frames, expected {f} (as ego)")
        if self.expert.ndim != 2 or self.expert.shape[1] != NUM_STATE or self.expert.shape[0] < 2:
            raise ValueError(f"episode.expert: shape {self.expert.shape}, expected (E >= 2, {NUM_STATE})")
        if not np.all(np.isfinite(self.ego)):
            raise ValueError("episode.ego: non-finite values")

    @property
    def num_frames(self) -> int:
        return int(self.ego.shape[0])

    @property
    def ego_speed(self) -> np.ndarray:
        """(F,) ego speed [m/s]."""
        return np.hypot(self.ego[:, AgentState.VX], self.ego[:, AgentState.VY])

    @property
    def duration_s(self) -> float:
        return (self.num_frames - 1) * self.dt
