"""The benchmark scores the expert as nuPlan does (docs/benchmark.md, "The expert's score on every
network type"): closed-loop windows have passenger-car egos by default and no contact of the
logged ego's box with another box; known answers on hand-built scenes."""

from __future__ import annotations

import numpy as np
import pytest

from int2planner.errors import InputError
from int2planner.scenario.types import AgentState, AgentType, LaneKind
from int2planner.sources.sumo.generate import GenerateConfig
from int2planner.sources.sumo.network import NetworkInfo
from int2planner.sources.sumo.recorder import Recording
from int2planner.sources.sumo.windows import (
    EGO_TYPES,
    WindowSpec,
    candidate_windows,
    logged_ego_collides,
    parse_ego_types,
)
from scenes import road_map, straight

CAR, BUS, TRUCK = int(AgentType.CAR), int(AgentType.BUS), int(AgentType.TRUCK)


def test_parse_ego_types():
    assert parse_ego_types("car") == (CAR,)
    assert parse_ego_types("truck, Car,bus,car") == tuple(sorted((CAR, BUS, TRUCK)))
    for bad in ("", "car,plane", "pedestrian"):
        with pytest.raises(InputError, match="--ego-types"):
            parse_ego_types(bad)


def test_closed_loop_windows_default_to_cars_and_training_windows_keep_every_vehicle():
    cl = GenerateConfig(horizon_s=15).spec
    assert cl.ego_types == (CAR,) and cl.collision_free
    tr = GenerateConfig(horizon_s=8).spec
    assert tr.ego_types == tuple(int(t) for t in EGO_TYPES) and not tr.collision_free
    opened = GenerateConfig(horizon_s=15, ego_types="car,bus,truck").spec
    assert opened.ego_types == tuple(sorted((CAR, BUS, TRUCK))) and opened.collision_free
    # the default leaves the settings (and so the resume check of older datasets) as they were
    assert "ego_types" not in GenerateConfig(horizon_s=15).settings()
    assert GenerateConfig(horizon_s=15, ego_types="bus").settings()["ego_types"] == "bus"
    with pytest.raises(InputError, match="--ego-types"):
        GenerateConfig(horizon_s=15, ego_types="tram")


def _recording(types: list[int], steps: int = 60) -> tuple[Recording, NetworkInfo]:
    m = road_map()
    lane_a0 = int(np.flatnonzero(m.lane_ids == "A_0")[0])
    n = len(types)
    states = np.stack([straight(10.0 * k, 0.0, 5.0, steps) for k in range(n)])
    rec = Recording(
        ids=[f"v{k}" for k in range(n)],
        types=np.array(types, np.int8),
        length=np.full(n, 4.5, np.float32),
        width=np.full(n, 1.8, np.float32),
        routes=[("A", "B")] * n,
        states=states,
        valid=np.ones((n, steps), bool),
        lane=np.full((n, steps), lane_a0, np.int32),
        tl_lanes=np.zeros(0, np.int32),
        tl_states=np.zeros((0, steps), np.int8),
    )
    kinds = m.kind
    assert kinds[lane_a0] == LaneKind.LANE
    return rec, NetworkInfo(map=m, lane_index={str(i): k for k, i in enumerate(m.lane_ids)})


def test_candidate_windows_take_only_the_ego_types_asked_for():
    rec, net = _recording([CAR, BUS, TRUCK, int(AgentType.PEDESTRIAN)])
    spec = WindowSpec(history_steps=5, future_steps=20, stride_steps=10)
    every = candidate_windows(rec, net, spec)
    assert set(every[:, 0].tolist()) == {0, 1, 2}
    cars_only = WindowSpec(history_steps=5, future_steps=20, stride_steps=10, ego_types=(CAR,))
    cars = candidate_windows(rec, net, cars_only)
    assert set(cars[:, 0].tolist()) == {0} and len(cars) == len(every) // 3


def _pair(other_y: float, steps: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """The ego at x = 0 .. and another 4.5 m x 1.8 m box beside it, ``other_y`` to the left."""
    ego = straight(0.0, 0.0, 5.0, steps)
    other = straight(0.0, other_y, 5.0, steps)
    return np.stack([ego, other]), np.ones((2, steps), bool)


SIZE = (np.array([4.5, 4.5]), np.array([1.8, 1.8]))


@pytest.mark.parametrize("gap_m, collides", [(1.79, True), (1.81, False)])
def test_logged_ego_collides_side_by_side(gap_m, collides):
    states, valid = _pair(gap_m)  # boxes 1.8 m wide: centres 1.79 m apart overlap by 1 cm
    assert logged_ego_collides(states, valid, *SIZE, t0=0) is collides


def test_logged_ego_collision_counts_only_from_t0_and_where_valid():
    states, valid = _pair(1.0)
    states[1, 10:, AgentState.Y] = 5.0  # alongside (overlapping) for the first 10 steps only
    assert logged_ego_collides(states, valid, *SIZE, t0=9)
    assert not logged_ego_collides(states, valid, *SIZE, t0=10)
    valid[1, :10] = False
    assert not logged_ego_collides(states, valid, *SIZE, t0=0)
    # a crossing box (heading 90 deg) whose centre is 3.0 m ahead: reaches 0.9 m back, the ego
    # 2.25 m forward, so they overlap; 3.2 m ahead they do not
    for ahead, expected in ((3.0, True), (3.2, False)):
        s, v = _pair(0.0)
        s[1, :, AgentState.X] = s[0, :, AgentState.X] + ahead
        s[1, :, AgentState.HEADING] = np.pi / 2
        assert logged_ego_collides(s, v, *SIZE, t0=0) is expected
    assert not logged_ego_collides(states[:1], valid[:1], SIZE[0][:1], SIZE[1][:1], t0=0)
