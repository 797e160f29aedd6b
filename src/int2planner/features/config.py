"""Settings of the feature builder (a frozen dataclass; presets live in :mod:`int2planner.model.config`)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from int2planner.planners.base import HISTORY_STEPS


class EgoIntention(StrEnum):
    """Where the ego's intention points come from (the paper's ablation of Table 2 and 4)."""

    ROUTE_ALL = "route_all"  # sampled along the primary and the secondary route polylines
    ROUTE_PRIMARY = "route_primary"  # sampled along the primary route only
    CLUSTER = "cluster"  # K-means centres of the ego's training endpoints (as for other agents)


@dataclass(frozen=True)
class FeatureConfig:
    """What the feature builder extracts; sizes are padded maxima per sample.

    Distances in metres, counts of elements. ``map_range_m`` is a radius around the ego (the
    paper's "range of about 200 m" is its diameter).
    """

    history_steps: int = HISTORY_STEPS
    future_steps: int = 80
    max_agents: int = 64  # the ego included
    agent_range_m: float = 100.0
    map_range_m: float = 100.0
    max_map_polylines: int = 256
    polyline_length_m: float = 20.0
    polyline_points: int = 10
    max_route_polylines: int = 32
    route_back_m: float = 10.0  # route polylines start this far behind the ego's projection
    route_ahead_m: float = 200.0
    intention_spacing_m: float = 4.0  # d_r
    num_ego_intentions: int = 64  # N_q
    intention_range_m: float = 120.0  # route intention points reach this far ahead, per route
    ego_intention: EgoIntention = EgoIntention.ROUTE_ALL
    num_agent_modes: int = 6  # K-means centres per agent type

    def __post_init__(self) -> None:
        object.__setattr__(self, "ego_intention", EgoIntention(self.ego_intention))
        if self.history_steps != HISTORY_STEPS:
            raise ValueError(
                f"history_steps: {self.history_steps}; the planner interface carries {HISTORY_STEPS} states"
            )
        for name in (
            "future_steps",
            "max_agents",
            "max_map_polylines",
            "polyline_points",
            "max_route_polylines",
            "num_ego_intentions",
            "num_agent_modes",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: {getattr(self, name)}, expected >= 1")
        if self.polyline_points < 2:
            raise ValueError(f"polyline_points: {self.polyline_points}, expected >= 2")
        for name in ("map_range_m", "agent_range_m", "polyline_length_m", "intention_spacing_m"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: {getattr(self, name)}, expected > 0")
        if self.intention_range_m < 0 or self.route_ahead_m <= 0 or self.route_back_m < 0:
            raise ValueError("intention_range_m, route_back_m must be >= 0 and route_ahead_m > 0")
