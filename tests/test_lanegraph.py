"""Lane-graph routing on the hand-made road map (known answers)."""

from __future__ import annotations

import numpy as np

from int2planner.scenario.lanegraph import LaneGraph, cut_route, nearest_lanes, route_polyline
from scenes import road_map


def _ids(m, seq):
    return [str(m.lane_ids[i]) for i in seq]


def test_shortest_path_follows_successors_and_changes_lane_when_needed():
    m = road_map()
    g = LaneGraph(m)
    ix = m.lane_index
    assert _ids(m, g.shortest_path(ix["A_0"], [ix["B_0"]])) == ["A_0", ":J_0", "B_0"]
    # C_0 is only reachable from A_1: one lane change, then the left-turn connector
    assert _ids(m, g.shortest_path(ix["A_0"], [ix["C_0"]])) == ["A_0", "A_1", ":J_L", "C_0"]
    assert g.shortest_path(ix["B_0"], [ix["A_0"]]) == []  # no way back


def test_secondary_routes_include_the_parallel_lane():
    m = road_map()
    g = LaneGraph(m)
    ix = m.lane_index
    primary = [ix["A_0"], ix[":J_0"], ix["B_0"]]
    sec = [_ids(m, s) for s in g.secondary_routes(primary, [ix["B_0"], ix["B_1"]])]
    assert ["A_1", ":J_1", "B_1"] in sec
    assert all(s != _ids(m, primary) for s in sec)


def test_route_polyline_and_cut():
    m = road_map()
    ix = m.lane_index
    pl = route_polyline(m, [ix["A_0"], ix[":J_0"], ix["B_0"]])
    assert np.all(np.diff(pl[:, 0]) > 0)  # joined without duplicate points
    assert pl[0].tolist() == [0, 0] and pl[-1].tolist() == [220, 0]
    assert cut_route(m, [ix["A_0"], ix[":J_0"], ix["B_0"]], 110.0) == [ix["A_0"], ix[":J_0"]]


def test_nearest_lanes_respects_heading():
    m = road_map()
    lanes, dist = nearest_lanes(m, np.array([50.0, 3.0]), heading=0.0)
    assert str(m.lane_ids[lanes[0]]) == "A_1"
    assert dist[0] == np.float64(0.5)
    lanes, _ = nearest_lanes(m, np.array([110.5, 50.0]), heading=np.pi)  # against C_0's direction
    assert "C_0" not in _ids(m, lanes)


def test_route_polyline_changes_lane_halfway_without_jumping_back():
    m = road_map()
    ix = m.lane_index
    pl, owner = route_polyline(m, [ix["A_0"], ix["A_1"], ix[":J_1"], ix["B_1"]], return_owner=True)
    assert np.all(np.diff(pl[:, 0]) >= 0)  # never goes backwards
    # on A_0 until x = 50, then on A_1 (y = 3.5) from x = 50
    on_a1 = pl[owner == ix["A_1"]]
    assert on_a1[0].tolist() == [50.0, 3.5]
    assert pl[owner == ix["A_0"]][-1].tolist() == [50.0, 0.0]
    assert pl[-1].tolist() == [220.0, 3.5]
