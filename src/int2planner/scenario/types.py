"""Enumerations of the scenario contract: agent types, map element kinds, light states, tags.

Integer enums are stored as small integers in the dataset shards; their values are part of the
on-disk format (bump ``FORMAT_VERSION`` in :mod:`int2planner.store` when changing them).
"""

from __future__ import annotations

from enum import IntEnum, StrEnum


class AgentType(IntEnum):
    """Traffic participant classes of the paper's private dataset."""

    CAR = 0
    BUS = 1
    TRUCK = 2
    CYCLIST = 3
    TRICYCLE = 4
    PEDESTRIAN = 5
    STATIC = 6  # road block, barrier, parked object

    @property
    def is_vehicle(self) -> bool:
        return self in (AgentType.CAR, AgentType.BUS, AgentType.TRUCK)

    @property
    def is_vulnerable(self) -> bool:
        """Vulnerable road users (nuPlan's VRU collision class)."""
        return self in (AgentType.CYCLIST, AgentType.TRICYCLE, AgentType.PEDESTRIAN)


class AgentState(IntEnum):
    """Columns of :attr:`AgentTracks.states` (units: m, m, rad, m/s, m/s)."""

    X = 0
    Y = 1
    HEADING = 2
    VX = 3
    VY = 4


class LaneKind(IntEnum):
    """Kinds of polyline map elements (:class:`MapData` lanes)."""

    LANE = 0  # a driving lane of a road
    CONNECTOR = 1  # a lane through a junction (nuPlan's lane connector)
    CROSSWALK = 2  # a pedestrian crossing over a road
    SIDEWALK = 3  # a pedestrian-only lane along a road
    BIKE_LANE = 4  # a bicycle-only lane

    @property
    def is_drivable(self) -> bool:
        return self in (LaneKind.LANE, LaneKind.CONNECTOR)


class AreaKind(IntEnum):
    """Kinds of polygon map elements (:class:`MapData` areas)."""

    WALKING_AREA = 0  # pedestrian area at a junction corner
    CROSSWALK = 1  # crosswalk given as a polygon (real datasets)
    DRIVABLE = 2  # drivable surface given as a polygon (real datasets)
    JUNCTION = 3  # intersection surface


class TrafficLightState(IntEnum):
    UNKNOWN = 0
    GREEN = 1
    YELLOW = 2
    RED = 3


class ScenarioType(StrEnum):
    """The 14 scenario types of nuPlan's Val14 / Test14 benchmarks."""

    STARTING_LEFT_TURN = "starting_left_turn"
    STARTING_RIGHT_TURN = "starting_right_turn"
    STARTING_STRAIGHT_TRAFFIC_LIGHT_INTERSECTION_TRAVERSAL = (
        "starting_straight_traffic_light_intersection_traversal"
    )
    STOPPING_WITH_LEAD = "stopping_with_lead"
    HIGH_LATERAL_ACCELERATION = "high_lateral_acceleration"
    HIGH_MAGNITUDE_SPEED = "high_magnitude_speed"
    LOW_MAGNITUDE_SPEED = "low_magnitude_speed"
    TRAVERSING_PICKUP_DROPOFF = "traversing_pickup_dropoff"
    WAITING_FOR_PEDESTRIAN_TO_CROSS = "waiting_for_pedestrian_to_cross"
    BEHIND_LONG_VEHICLE = "behind_long_vehicle"
    STATIONARY_IN_TRAFFIC = "stationary_in_traffic"
    NEAR_MULTIPLE_VEHICLES = "near_multiple_vehicles"
    CHANGING_LANE = "changing_lane"
    FOLLOWING_LANE_WITH_LEAD = "following_lane_with_lead"
