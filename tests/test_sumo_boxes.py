"""Placing boxes from SUMO's front-bumper tracks, offline and live (known geometry, no SUMO run)."""

from __future__ import annotations

import numpy as np

from int2planner.scenario.types import AgentState
from int2planner.simulation.world import box_from_front_path
from int2planner.sources.sumo.recorder import boxes_from_fronts


def _fronts(xy: np.ndarray, heading: np.ndarray, speed: float) -> np.ndarray:
    st = np.zeros((1, len(xy), len(AgentState)))
    st[0, :, AgentState.X : AgentState.Y + 1] = xy
    st[0, :, AgentState.HEADING] = heading
    st[0, :, AgentState.VX] = speed
    return st


def test_straight_drive_centre_is_half_a_length_behind_the_front():
    x = np.arange(50) * 1.0
    st = _fronts(np.stack([x, np.zeros(50)], 1), np.zeros(50), 10.0)
    boxes_from_fronts(st, np.ones((1, 50), bool), np.array([4.0]))
    np.testing.assert_allclose(st[0, :, AgentState.X], x - 2.0)
    np.testing.assert_allclose(st[0, :, AgentState.HEADING], 0.0)
    np.testing.assert_allclose(st[0, :, AgentState.VX], 10.0)


def test_in_a_turn_both_bumpers_stay_on_the_path():
    r, length = 10.0, 4.0
    a = np.linspace(0.0, np.pi / 2, 200)  # front drives a quarter circle, counter-clockwise
    xy = np.stack([r * np.cos(a), r * np.sin(a)], 1)
    st = _fronts(xy, a + np.pi / 2, 5.0)
    boxes_from_fronts(st, np.ones((1, 200), bool), np.array([length]))
    late = slice(100, None)  # the rear is on the arc too once the front has driven a length
    centre = st[0, late, AgentState.X : AgentState.Y + 1]
    # the rear is L of driving (of arc) behind the front, so the centre is the midpoint of a chord
    # spanning an angle L / r: r cos(L / 2r) from the circle's centre
    np.testing.assert_allclose(np.linalg.norm(centre, axis=1), r * np.cos(length / (2 * r)), atol=1e-4)
    # the front is half a length ahead of the centre along the heading
    h = st[0, late, AgentState.HEADING]
    chord = 2 * r * np.sin(length / (2 * r))
    front = centre + chord / 2 * np.stack([np.cos(h), np.sin(h)], 1)
    np.testing.assert_allclose(front, xy[late], atol=1e-3)


def test_live_boxes_in_closed_loop_match_the_dataset_boxes():
    """Reactive simulation boxes a vehicle from its front path the way the dataset did."""
    r, length = 10.0, 4.0
    a = np.linspace(0.0, np.pi / 2, 200)
    xy = np.stack([r * np.cos(a), r * np.sin(a)], 1)
    path = np.column_stack([xy, a + np.pi / 2])
    st = _fronts(xy, a + np.pi / 2, 5.0)
    boxes_from_fronts(st, np.ones((1, 200), bool), np.array([length]))
    for n in (1, 3, 50, 200):  # short paths extend straight back along the first heading
        centre, heading = box_from_front_path(path[:n], length)
        np.testing.assert_allclose(centre, st[0, n - 1, AgentState.X : AgentState.Y + 1], atol=1e-9)
        assert abs(np.angle(np.exp(1j * (heading - st[0, n - 1, AgentState.HEADING])))) < 1e-9
    # straight: half a length behind the front
    line = np.column_stack([np.arange(10.0), np.zeros(10), np.zeros(10)])
    centre, heading = box_from_front_path(line, length)
    np.testing.assert_allclose(centre, [9.0 - 2.0, 0.0])
    assert heading == 0.0
