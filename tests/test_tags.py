"""Scenario-type tags: one hand-made case per tag, with a near miss that must not be tagged."""

from __future__ import annotations

import numpy as np
import pytest

from int2planner.scenario.tags import tag_scenario
from int2planner.scenario.types import AgentType, ScenarioType, TrafficLightState
from scenes import scenario, straight, track

CAR = AgentType.CAR


def _circle(radius: float, speed: float, steps: int = 101) -> np.ndarray:
    t = np.arange(steps) * 0.1
    a = -np.pi / 2 + speed * t / radius
    xy = np.stack([radius * np.cos(a), radius * (np.sin(a) + 1.0)], 1)
    return track(xy, heading=np.angle(np.exp(1j * (a + np.pi / 2))))


def _stopping(lead_x: float | None):
    ego = straight(20, 0, 6.0, accel=-1.0)  # v(t0) = 4 m/s, stops 4 s later at x = 38
    others = [] if lead_x is None else [(straight(lead_x, 0, 0.0), CAR, 4.0, 1.8)]
    return scenario(ego, others)


CASES = {
    ScenarioType.HIGH_MAGNITUDE_SPEED: (
        lambda: scenario(straight(0, 0, 10.0)),
        lambda: scenario(straight(0, 0, 5.0)),
    ),
    ScenarioType.LOW_MAGNITUDE_SPEED: (
        lambda: scenario(straight(10, 0, 0.8)),
        lambda: scenario(straight(10, 0, 2.0)),
    ),
    ScenarioType.STATIONARY_IN_TRAFFIC: (
        lambda: scenario(
            straight(50, 0, 0.0),
            [(straight(x, y, 0.0), CAR, 4.5, 1.9) for x, y in ((57, 0), (50, 3.5), (43, 0))],
        ),
        lambda: scenario(straight(50, 0, 0.0), [(straight(57, 0, 0.0), CAR, 4.5, 1.9)]),
    ),
    ScenarioType.FOLLOWING_LANE_WITH_LEAD: (
        lambda: scenario(straight(10, 0, 8.0), [(straight(22, 0, 8.0), CAR, 4.5, 1.9)]),
        lambda: scenario(straight(10, 0, 8.0), [(straight(60, 0, 8.0), CAR, 4.5, 1.9)]),
    ),
    ScenarioType.STOPPING_WITH_LEAD: (lambda: _stopping(47.25), lambda: _stopping(None)),
    ScenarioType.BEHIND_LONG_VEHICLE: (
        lambda: scenario(straight(10, 0, 5.0), [(straight(24.25, 0, 5.0), AgentType.TRUCK, 12.0, 2.5)]),
        lambda: scenario(straight(10, 0, 5.0), [(straight(24.25, 0, 5.0), CAR, 4.5, 1.9)]),
    ),
    ScenarioType.NEAR_MULTIPLE_VEHICLES: (
        lambda: scenario(
            straight(10, 0, 8.0), [(straight(x, 3.5, 8.0), CAR, 4.5, 1.9) for x in (-2, 4, 10, 16, 22)]
        ),
        lambda: scenario(straight(10, 0, 8.0), [(straight(x, 3.5, 8.0), CAR, 4.5, 1.9) for x in (4, 10, 16)]),
    ),
    ScenarioType.CHANGING_LANE: (
        lambda: scenario(straight(10, 0, 8.0), primary=["A_0", "A_1", ":J_1", "B_1"]),
        lambda: scenario(straight(10, 0, 8.0), primary=["A_0", ":J_0", "B_0"]),
    ),
    ScenarioType.STARTING_LEFT_TURN: (
        lambda: scenario(straight(70, 3.5, 8.0), primary=["A_1", ":J_L", "C_0"]),
        lambda: scenario(straight(70, 3.5, 8.0), primary=["A_1", ":J_1", "B_1"]),
    ),
    ScenarioType.STARTING_RIGHT_TURN: (
        lambda: scenario(straight(70, 0, 8.0), primary=["A_0", ":J_R", "D_0"]),
        lambda: scenario(straight(70, 3.5, 8.0), primary=["A_1", ":J_L", "C_0"]),
    ),
    ScenarioType.STARTING_STRAIGHT_TRAFFIC_LIGHT_INTERSECTION_TRAVERSAL: (
        lambda: scenario(straight(70, 0, 8.0), lights={":J_0": TrafficLightState.GREEN}),
        lambda: scenario(straight(70, 0, 8.0)),  # same junction, no traffic light
    ),
    ScenarioType.HIGH_LATERAL_ACCELERATION: (
        lambda: scenario(_circle(20.0, 8.0)),  # v^2 / r = 3.2 m/s^2
        lambda: scenario(_circle(200.0, 8.0)),  # 0.32 m/s^2
    ),
    ScenarioType.WAITING_FOR_PEDESTRIAN_TO_CROSS: (
        lambda: scenario(
            straight(120, 0, 0.2),
            [
                (
                    track(np.stack([np.full(101, 130.0), np.linspace(-3, 7, 101)], 1)),
                    AgentType.PEDESTRIAN,
                    0.3,
                    0.5,
                )
            ],
        ),
        lambda: scenario(
            straight(120, 0, 0.2),
            [
                (
                    track(np.stack([np.full(101, 100.0), np.linspace(-3, 7, 101)], 1)),
                    AgentType.PEDESTRIAN,
                    0.3,
                    0.5,
                )
            ],
        ),  # behind the ego
    ),
}


@pytest.mark.parametrize("tag", list(CASES), ids=[str(t) for t in CASES])
def test_tag_positive_and_near_miss(tag):
    positive, negative = CASES[tag]
    s = positive()
    s.validate()
    assert str(tag) in tag_scenario(s)
    assert str(tag) not in tag_scenario(negative())


def test_every_derivable_type_has_a_case():
    missing = set(ScenarioType) - set(CASES) - {ScenarioType.TRAVERSING_PICKUP_DROPOFF}
    assert not missing
