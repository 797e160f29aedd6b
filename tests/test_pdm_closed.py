"""PDM-Closed's scoring against the closed-loop metrics it approximates, on hand-made scenes with
known answers (tests/scenes.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from int2planner.dynamics import VehicleParams, state_from_kinematics
from int2planner.metrics.closed_loop.mapgeom import map_geometry
from int2planner.planners.base import initialization_for, planner_input_from_scenario
from int2planner.planners.common import Path
from int2planner.planners.common import ego_accel as _ego_accel
from int2planner.planners.pdm_closed import PDMClosedPlanner, _corners, _start_lane
from int2planner.scenario.containers import Ragged
from int2planner.scenario.types import AgentState, AgentType, AreaKind
from scenes import scenario, straight

EGO_L, EGO_W = 4.5, 1.9
# the junction of tests/scenes.py's road map as an area polygon: x 100 .. 120, y -10 .. 13.5
ON_THE_LANE = [(40.0 + k, 0.0, 0.0) for k in range(11)]  # a proposal along the middle of A_0
JUNCTION = np.array([[100.0, -10.0], [120.0, -10.0], [120.0, 13.5], [100.0, 13.5]])


def _planner(junction: bool = False) -> PDMClosedPlanner:
    sc = scenario(straight(0.0, 0.0, 10.0))
    if junction:
        m = dataclasses.replace(
            sc.map,
            area_ids=np.array(["J"]),
            area_kind=np.array([AreaKind.JUNCTION], np.int8),
            area_polygons=Ragged.from_list([JUNCTION], np.float64, width=2),
        )
        sc = dataclasses.replace(sc, map=m)
    pdm = PDMClosedPlanner()
    pdm.initialize(initialization_for(pdm, sc))
    return pdm


def _boxes(poses: list[list[tuple[float, float, float]]]) -> np.ndarray:
    """(P, T + 1, 5) ego boxes of proposals given as poses (x, y, heading); row 0 = the present."""
    b = np.zeros((len(poses), len(poses[0]), 5))
    b[..., :3] = np.asarray(poses, float)
    b[..., 3], b[..., 4] = 0.5 * EGO_L, 0.5 * EGO_W
    return b


def test_pdm_drivable_uses_the_metrics_area_junctions_included():
    # a box in the junction square between the straight and the right-turn connectors: off every
    # lane polygon (the old lane-strip check failed it), inside the junction area (the metric passes it)
    inside_junction = [(50.0, 0.0, 0.0), (116.0, -5.0, 0.0)]
    # a box past the dead end of B_0 (x = 220): its front corners 1 m beyond it, which the old
    # check's round lane-end caps (radius: half the lane width, 1.75 m) let through
    past_the_end = [(50.0, 0.0, 0.0), (221.0 - EGO_L / 2, 0.0, 0.0)]
    on_the_lane = [(50.0, 0.0, 0.0), (51.0, 0.0, 0.0)]
    boxes = _boxes([inside_junction, past_the_end, on_the_lane])
    for junction, want in ((True, [1.0, 0.0, 1.0]), (False, [0.0, 0.0, 1.0])):
        pdm = _planner(junction)
        assert pdm._drivable(boxes).tolist() == want
        # the distance is the metric's own (capped at the 2 m the area is clipped around the boxes)
        metric = map_geometry(pdm._init.map).distance_outside(_corners(boxes[:, 1:]))
        want_m = np.minimum(metric.reshape(3, -1).max(axis=1), 2.0)
        np.testing.assert_allclose(pdm.last_outside_m, want_m, atol=1e-9)
    assert pdm.last_outside_m[1] == pytest.approx(1.0)


@pytest.mark.parametrize(("outside_m", "ok"), [(0.1, True), (0.25, False), (0.35, False)])
def test_pdm_drivable_tolerance_has_a_margin_below_the_metrics(outside_m, ok):
    # right edge of A_0 at y = -1.75; the metric fails at 0.3 m, PDM at 0.2 m (tracking margin)
    y = -1.75 - outside_m + EGO_W / 2
    pdm = _planner()
    got = pdm._drivable(_boxes([[(50.0, 0.0, 0.0), (50.0, y, 0.0)], ON_THE_LANE[:2]]))
    assert got.tolist() == [float(ok), 1.0]
    assert pdm.last_outside_m[0] == pytest.approx(outside_m)


def test_pdm_drivable_checks_every_step_but_not_the_present():
    # out by 0.5 m only at step 3 (the old check looked every 5 steps: 0, 5, 10 ...)
    y_out = -1.75 - 0.5 + EGO_W / 2
    steps = [(50.0 + k, 0.0, 0.0) for k in range(11)]
    steps[3] = (53.0, y_out, 0.0)
    pdm = _planner()
    assert pdm._drivable(_boxes([steps, ON_THE_LANE])).tolist() == [0.0, 1.0]
    # the present off the road does not fail every proposal (none can change it)
    present_out = [(50.0, y_out, 0.0)] + [(50.0 + k, 0.0, 0.0) for k in range(1, 11)]
    assert pdm._drivable(_boxes([present_out, ON_THE_LANE])).tolist() == [1.0, 1.0]


def test_pdm_drivable_when_every_proposal_leaves_keeps_the_least_bad():
    # all three off the road: not all failed (which made the first proposal win by default), the
    # least-violating one (and those within 5 cm of it) stays in the running
    def out_by(d):
        return [(50.0, 0.0, 0.0), (50.0, -1.75 - d + EGO_W / 2, 0.0)]

    pdm = _planner()
    assert pdm._drivable(_boxes([out_by(0.9), out_by(0.4), out_by(0.42)])).tolist() == [0.0, 1.0, 1.0]


def test_pdm_simulates_from_the_present_acceleration():
    # braking at 2 m/s^2 now: the proposals start from it (the closed loop's tracker limits the
    # jerk from the previous acceleration), not from 0
    sc = scenario(straight(0.0, 0.0, 12.0, accel=-2.0))
    pin = planner_input_from_scenario(sc)
    assert _ego_accel(pin) == pytest.approx(-2.0, abs=1e-6)
    pdm = PDMClosedPlanner()
    pdm.initialize(initialization_for(pdm, sc))
    pdm.compute_trajectory(pin)
    assert pdm._accel0 == pytest.approx(-2.0, abs=1e-6)
    h = pin.history
    assert h.states[0, -1, AgentState.VX] == pytest.approx(12.0 - 2.0 * 2.0)


def test_pdm_ttc_counts_a_car_alongside_while_the_ego_is_between_lanes():
    # the ego 1 m left of A_0's centre (between lanes), drifting left at 0.15 rad and 10 m/s; a
    # car in A_1 alongside, its centre 3 m behind the ego's: the TTC metric projects both ahead
    # and finds them overlapping within 0.9 s (the car counts: the ego is between lanes and the
    # car is not behind, < 150 deg from the rear axle). The old check only looked at cars ahead
    # of the ego's centre.
    heading, v = 0.15, 10.0
    t = np.arange(4) * 0.1
    x, y = 50.0 + v * np.cos(heading) * t, 1.0 + v * np.sin(heading) * t
    states = state_from_kinematics(x, y, np.full(4, heading), np.full(4, v), np.zeros(4), VehicleParams())
    car = straight(50.0 - 3.0 - 2.0 * v, 3.5, v)  # at x = 47 m now (step 20)
    sc = scenario(straight(30.0, 0.0, v), others=[(car, AgentType.CAR, EGO_L, EGO_W)])
    pdm = PDMClosedPlanner()
    pdm.initialize(initialization_for(pdm, sc))
    pin = planner_input_from_scenario(sc)
    centre = Path.from_points(np.array([[0.0, 0.0], [220.0, 0.0]]))
    pdm._score(states[None, 1:], states[:1], pin, centre, 50.0, EGO_L, EGO_W)
    assert pdm.last_parts["ttc"].tolist() == [0.0]
    assert pdm.last_parts["collision"].tolist() == [1.0]  # no contact within the 0.3 s simulated
    # the same car 3 m further left (in no one's way) does not count
    far = straight(50.0 - 3.0 - 2.0 * v, 6.5, v)
    sc = scenario(straight(30.0, 0.0, v), others=[(far, AgentType.CAR, EGO_L, EGO_W)])
    pdm._score(states[None, 1:], states[:1], planner_input_from_scenario(sc), centre, 50.0, EGO_L, EGO_W)
    assert pdm.last_parts["ttc"].tolist() == [1.0]


def test_pdm_centreline_starts_on_the_primary_route_where_connectors_branch():
    # where a secondary route's turn and the primary route's straight connector overlap, the
    # primary one starts the centreline (a secondary start led, in krems car_793_00720, to a
    # shortest path back to the route's end through a U-turn)
    m = scenario(straight(0.0, 0.0, 10.0)).map
    j_1, j_l, a_1, b_1 = (m.lane_index[k] for k in (":J_1", ":J_L", "A_1", "B_1"))
    primary = np.array([a_1, j_1, b_1])
    assert _start_lane(np.array([j_l, j_1]), np.array([0.0, 0.1]), primary) == j_1
    assert _start_lane(np.array([j_l, j_1]), np.array([0.0, 0.6]), primary) == j_l  # clearly nearer
    # and in a scene (a regression check: here the old start was right too), the ego 0.5 m into
    # the junction on A_1, with a left-turn secondary route
    ego = straight(100.5 - 2.0 * 10.0, 3.5, 10.0)
    sc = scenario(ego, primary=["A_1", ":J_1", "B_1"], secondary=[["A_1", ":J_L", "C_0"]])
    pdm = PDMClosedPlanner()
    pdm.initialize(initialization_for(pdm, sc))
    pdm.compute_trajectory(planner_input_from_scenario(sc))
    lanes = [str(sc.map.lane_ids[i]) for i in pdm._cache[0]]
    assert lanes[:2] == [":J_1", "B_1"]
