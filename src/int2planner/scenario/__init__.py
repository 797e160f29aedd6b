"""The scenario contract: typed containers, enums, lane-graph routing and scenario-type tags."""

from int2planner.scenario.containers import (
    AgentTracks,
    MapData,
    Ragged,
    Route,
    Scenario,
    SimRestart,
    TrafficLights,
)
from int2planner.scenario.types import (
    AgentState,
    AgentType,
    AreaKind,
    LaneKind,
    ScenarioType,
    TrafficLightState,
)

__all__ = [
    "AgentState",
    "AgentTracks",
    "AgentType",
    "AreaKind",
    "LaneKind",
    "MapData",
    "Ragged",
    "Route",
    "Scenario",
    "ScenarioType",
    "SimRestart",
    "TrafficLightState",
    "TrafficLights",
]
