"""What the closed-loop metrics see of one simulated episode."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from int2planner.scenario.containers import NUM_STATE, AgentTracks, MapData
from int2planner.scenario.types import AgentState

DT_S = 0.1
#: nuPlan's ego (a Chrysler Pacifica, 5.176 m long) has its rear axle 1.461 m behind the box
#: centre; other egos keep that fraction of their length.
REAR_AXLE_TO_CENTER_FRACTION = 1.461 / 5.176


@dataclass(frozen=True)
class EpisodeLog:
    """One closed-loop episode over ``F`` frames at ``dt`` (frame 0 is the scenario's t0).

    - ``ego``: (F, S) simulated ego box centre x, y [m], heading [rad], vx, vy [m/s]
      (columns :class:`AgentState`);
    - ``ego_length``, ``ego_width``: ego box size [m];
    - ``agents``: :class:`AgentTracks` of the other agents over the same ``F`` frames;
    - ``expert``: (E, S) the logged ego from t0 (E >= 2), the reference for progress;
    - ``route``: (R,) int lane indices of the expert's route (the scenario's primary route);
    - ``map``: the scenario's :class:`MapData`;
    - ``ego_accel``: optional (F, 2) the ego's state accelerations [lon, lat] [m/s^2] in its own
      frame, where the simulator recorded them (else the comfort metric derives them from ``ego``);
    - ``rear_axle_to_center_m``: distance [m] from the ego's rear axle forward to its box centre
      (default: nuPlan's fraction of ``ego_length``).
    """

    ego: np.ndarray
    ego_length: float
    ego_width: float
    agents: AgentTracks
    expert: np.ndarray
    route: np.ndarray
    map: MapData
    dt: float = DT_S
    ego_accel: np.ndarray | None = None
    rear_axle_to_center_m: float | None = None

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
        if self.ego_accel is not None:
            a = self.ego_accel
            if not isinstance(a, np.ndarray) or a.shape != (f, 2) or not np.all(np.isfinite(a)):
                raise ValueError(
                    f"episode.ego_accel: shape {getattr(a, 'shape', None)}, expected finite ({f}, 2)"
                )
        if self.rear_axle_to_center_m is None:
            object.__setattr__(self, "rear_axle_to_center_m", REAR_AXLE_TO_CENTER_FRACTION * self.ego_length)

    @property
    def ego_rear_axle(self) -> np.ndarray:
        """(F, 2) the ego's rear-axle position [m] (nuPlan's reference for ahead / behind)."""
        h = self.ego[:, AgentState.HEADING]
        d = float(self.rear_axle_to_center_m)
        return self.ego[:, : AgentState.Y + 1] - d * np.stack([np.cos(h), np.sin(h)], axis=-1)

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
