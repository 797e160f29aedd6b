"""Named columns of every packed feature axis; input sizes are ``len(Enum)``, never typed by hand.

One-hot blocks are spelled out member by member and tied to the enums they encode by the lookup
tables below, which fail at import if an enum gains a member without a column.
"""

from __future__ import annotations

from enum import IntEnum

from int2planner.scenario.types import AgentType, LaneKind, TrafficLightState


class AgentFeature(IntEnum):
    """Columns of the agent history features, in the ego frame at t0 (m, rad as cos/sin, m/s, s)."""

    X = 0
    Y = 1
    COS_HEADING = 2
    SIN_HEADING = 3
    VX = 4
    VY = 5
    LENGTH = 6
    WIDTH = 7
    TIME = 8  # step time relative to t0 [s], <= 0
    IS_EGO = 9
    TYPE_CAR = 10
    TYPE_BUS = 11
    TYPE_TRUCK = 12
    TYPE_CYCLIST = 13
    TYPE_TRICYCLE = 14
    TYPE_PEDESTRIAN = 15
    TYPE_STATIC = 16


class MapFeature(IntEnum):
    """Columns of map polyline points, in the ego frame at t0 (m, unit vector, m/s)."""

    X = 0
    Y = 1
    DIR_X = 2  # unit tangent of the centreline at the point
    DIR_Y = 3
    LEFT_WIDTH = 4  # distance centreline -> left boundary [m]
    RIGHT_WIDTH = 5
    SPEED_LIMIT = 6  # [m/s], 0 when unknown
    HAS_SPEED_LIMIT = 7
    KIND_LANE = 8
    KIND_CONNECTOR = 9
    KIND_CROSSWALK = 10
    KIND_SIDEWALK = 11
    KIND_BIKE_LANE = 12
    NO_TRAFFIC_LIGHT = 13
    TL_UNKNOWN = 14
    TL_GREEN = 15
    TL_YELLOW = 16
    TL_RED = 17


class RouteFeature(IntEnum):
    """Columns of route polyline points, in the ego frame at t0 (m, unit vector, m/s)."""

    X = 0
    Y = 1
    DIR_X = 2
    DIR_Y = 3
    IS_PRIMARY = 4  # 1 on the primary route, 0 on a secondary one
    ARC_LENGTH = 5  # distance along the route from the ego's projection [m] (negative behind)
    SPEED_LIMIT = 6
    HAS_SPEED_LIMIT = 7
    IS_CONNECTOR = 8
    NO_TRAFFIC_LIGHT = 9
    TL_UNKNOWN = 10
    TL_GREEN = 11
    TL_YELLOW = 12
    TL_RED = 13


AGENT_TYPE_COLUMN: dict[AgentType, AgentFeature] = {t: AgentFeature[f"TYPE_{t.name}"] for t in AgentType}
LANE_KIND_COLUMN: dict[LaneKind, MapFeature] = {k: MapFeature[f"KIND_{k.name}"] for k in LaneKind}
MAP_TL_COLUMN: dict[TrafficLightState, MapFeature] = {
    s: MapFeature[f"TL_{s.name}"] for s in TrafficLightState
}
ROUTE_TL_COLUMN: dict[TrafficLightState, RouteFeature] = {
    s: RouteFeature[f"TL_{s.name}"] for s in TrafficLightState
}

NUM_AGENT_FEATURES = len(AgentFeature)
NUM_MAP_FEATURES = len(MapFeature)
NUM_ROUTE_FEATURES = len(RouteFeature)
