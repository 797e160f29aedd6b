"""Headings of the learned planner's trajectories (regressed points carry no heading)."""

from __future__ import annotations

import numpy as np

from int2planner.planners.int2planner import plan_to_trajectory


def test_straight_plan_points_along_the_road():
    t = plan_to_trajectory(np.stack([np.arange(1, 81) * 1.0, np.zeros(80)], 1), np.array([0.0, 0.0, 0.3]))
    np.testing.assert_allclose(t.heading, 0.0, atol=1e-12)


def test_a_jittering_stop_keeps_the_present_heading():
    jitter = np.random.default_rng(0).normal(0.0, 0.03, (80, 2))  # 3 cm noise around the present
    t = plan_to_trajectory(jitter, np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(t.heading, 1.0)


def test_a_turn_follows_the_arc_within_half_the_baseline_angle():
    a = np.linspace(0, np.pi / 2, 81)[1:]  # 20 m radius left turn, 0.4 m per step
    xy = np.stack([20 * np.sin(a), 20 * (1 - np.cos(a))], 1)
    t = plan_to_trajectory(xy, np.array([0.0, 0.0, 0.0]))
    err = np.abs(np.angle(np.exp(1j * (t.heading - a))))
    assert err.max() < 1.0 / 20  # baseline 1 m on a 20 m radius: at most 0.05 rad behind


def test_the_bundled_checkpoint_loads_by_default_and_plans():
    from int2planner.planners.base import planner_initialization_from_scenario, planner_input_from_scenario
    from int2planner.planners.registry import make_planner
    from scenes import scenario, straight

    planner = make_planner("int2planner")  # no --checkpoint: the one shipped in the package
    s = scenario(straight(10, 0, 8.0))
    planner.initialize(planner_initialization_from_scenario(s))
    traj = planner.compute_trajectory(planner_input_from_scenario(s))
    assert traj.num_steps == 80 and np.all(np.isfinite(traj.poses))
    # on an empty straight road at 8 m/s the plan goes forward along the lane
    assert traj.xy[-1, 0] > s.ego_states[s.current_index, 0] + 20
    assert abs(traj.xy[-1, 1]) < 3.0


def test_headings_from_the_models_velocity_follow_an_arc_exactly_and_hold_when_stopped():
    a = np.linspace(0, np.pi / 2, 81)[1:]
    xy = np.stack([20 * np.sin(a), 20 * (1 - np.cos(a))], 1)
    speed = 20 * (np.pi / 2) / 8.0  # [m/s] along the arc
    vel = speed * np.stack([np.cos(a), np.sin(a)], 1)
    t = plan_to_trajectory(xy, np.array([0.0, 0.0, 0.0]), vel)
    np.testing.assert_allclose(np.angle(np.exp(1j * (t.heading - a))), 0.0, atol=1e-9)
    # stopped (|v| < 0.5 m/s, noisy direction) or moving backwards: the present heading is held
    rng = np.random.default_rng(1)
    slow = rng.normal(0.0, 0.1, (80, 2))
    t = plan_to_trajectory(np.zeros((80, 2)), np.array([0.0, 0.0, 0.7]), slow)
    np.testing.assert_allclose(t.heading, 0.7)
    back = np.tile([-2.0, 0.0], (80, 1))
    t = plan_to_trajectory(np.zeros((80, 2)), np.array([0.0, 0.0, 0.0]), back)
    np.testing.assert_allclose(t.heading, 0.0)
