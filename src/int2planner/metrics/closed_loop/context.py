"""Per-episode quantities shared by several metrics, computed once."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from int2planner.geometry import box_corners
from int2planner.metrics.closed_loop.episode import EpisodeLog
from int2planner.metrics.closed_loop.mapgeom import (
    MapGeometry,
    driven_lanes,
    in_single_or_connected_lanes,
    map_geometry,
)
from int2planner.scenario.types import AgentState


@dataclass(frozen=True, eq=False)
class EpisodeContext:
    """Lazily computed, shared views of an :class:`EpisodeLog`."""

    log: EpisodeLog

    @cached_property
    def geom(self) -> MapGeometry:
        return map_geometry(self.log.map)

    @cached_property
    def ego_corners(self) -> np.ndarray:
        """(F, 4, 2) ego corners (:class:`Corner` order)."""
        e = self.log.ego
        return box_corners(
            e[:, : AgentState.Y + 1], e[:, AgentState.HEADING], self.log.ego_length, self.log.ego_width
        )

    @cached_property
    def ego_rear_axle(self) -> np.ndarray:
        """(F, 2) the ego's rear-axle position [m]."""
        return self.log.ego_rear_axle

    @cached_property
    def agent_corners(self) -> np.ndarray:
        """(N, F, 4, 2) corners of the other agents (meaningless where invalid)."""
        a = self.log.agents
        return box_corners(a.xy, a.heading, a.length[:, None], a.width[:, None])

    @cached_property
    def ego_lane(self) -> np.ndarray:
        """(F,) the lane of the ego's centre per frame (-1 off every drivable lane)."""
        e = self.log.ego
        return driven_lanes(self.geom, e[:, : AgentState.Y + 1], e[:, AgentState.HEADING])

    @cached_property
    def in_one_lane(self) -> np.ndarray:
        """(F,) bool, the ego is within one lane or connected lanes (not changing lanes)."""
        return in_single_or_connected_lanes(self.geom, self.ego_corners)
