"""Map matching and route recovery on the hand-made road map (known answers)."""

from __future__ import annotations

import itertools

import numpy as np

from int2planner.scenario.lanegraph import LaneGraph
from int2planner.scenario.matching import match_trajectory, recover_route
from scenes import road_map


def _path(points: list[tuple[float, float]], step: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    pts = [np.asarray(points[0], float)]
    for a, b in itertools.pairwise(points):
        a, b = np.asarray(a, float), np.asarray(b, float)
        n = max(1, int(np.linalg.norm(b - a) / step))
        pts += [a + (b - a) * k / n for k in range(1, n + 1)]
    xy = np.array(pts)
    d = np.gradient(xy, axis=0)
    return xy, np.arctan2(d[:, 1], d[:, 0])


def _names(m, lanes):
    return [str(m.lane_ids[i]) for i in lanes]


def test_straight_through_the_junction():
    m = road_map()
    g = LaneGraph(m)
    xy, h = _path([(20, 0.2), (160, -0.1)])
    assert _names(m, match_trajectory(g, xy, h)) == ["A_0", ":J_0", "B_0"]
    r = recover_route(g, xy, h)
    assert _names(m, r.primary[:3]) == ["A_0", ":J_0", "B_0"]
    np.testing.assert_allclose(r.destination, [160, 0], atol=1e-6)
    assert "A_1" in {str(m.lane_ids[s[0]]) for s in (r.secondary[k] for k in range(len(r.secondary)))}


def test_right_turn():
    m = road_map()
    g = LaneGraph(m)
    arc = [(100 + 10 * np.sin(a), -10 + 10 * np.cos(a)) for a in np.linspace(0, np.pi / 2, 12)]
    xy, h = _path([(60, 0), *arc, (110, -60)])
    assert _names(m, match_trajectory(g, xy, h)) == ["A_0", ":J_R", "D_0"]


def test_lane_change_then_left_turn():
    m = road_map()
    g = LaneGraph(m)
    arc = [(100 + 10 * np.sin(a), 13.5 - 10 * np.cos(a)) for a in np.linspace(0, np.pi / 2, 12)]
    xy, h = _path([(10, 0), (40, 0), (60, 3.5), (100, 3.5), *arc, (110, 60)])
    assert _names(m, match_trajectory(g, xy, h)) == ["A_0", "A_1", ":J_L", "C_0"]


def test_stationary_ego_gets_its_lane():
    m = road_map()
    g = LaneGraph(m)
    xy = np.array([[50.0, 3.4]] * 30)
    h = np.zeros(30)
    r = recover_route(g, xy, h)
    assert _names(m, r.primary[:3]) == ["A_1", ":J_1", "B_1"]


def test_driving_against_every_lane_falls_back_to_the_nearest():
    m = road_map()
    g = LaneGraph(m)
    # at (110, 30) only C_0 (northbound) is near; driving south is against it: still matched
    xy = np.array([[110.0, 30.0], [110.0, 29.0]])
    assert _names(m, match_trajectory(g, xy, np.full(2, -np.pi / 2))) == ["C_0"]
