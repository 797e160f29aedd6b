"""Known-answer tests of the closed-loop metrics on hand-made scenes (tests/scenes.py road map)."""

from __future__ import annotations

import numpy as np
import pytest

from int2planner.geometry import box_corners, boxes_overlap
from int2planner.metrics.closed_loop import EpisodeContext, EpisodeLog, combine, score_episode
from int2planner.metrics.closed_loop.collisions import (
    CollisionType,
    find_collisions,
    no_ego_at_fault_collisions,
)
from int2planner.metrics.closed_loop.comfort import (
    AccelIndex,
    comfort_checks,
    comfort_signals,
    ego_is_comfortable,
)
from int2planner.metrics.closed_loop.drivable_area import (
    drivable_area_compliance,
    max_corner_distance_outside,
)
from int2planner.metrics.closed_loop.driving_direction import driving_direction_compliance, max_wrong_way_m
from int2planner.metrics.closed_loop.progress import ego_is_making_progress, progress_ratio
from int2planner.metrics.closed_loop.speed_limit import speed_limit_compliance
from int2planner.metrics.closed_loop.ttc import time_to_collision, time_to_collision_within_bound
from int2planner.scenario.containers import AgentTracks
from int2planner.scenario.types import AgentState, AgentType
from scenes import road_map

MAP = road_map()
F = 151  # 15 s


def drive(x0: float, y: float, speeds, heading: float = 0.0) -> np.ndarray:
    """(F, S) states along a straight line at per-frame speeds (scalar or (F,)) [m/s]."""
    v = np.broadcast_to(np.asarray(speeds, float), (F,)).copy()
    d = np.concatenate([[0.0], np.cumsum(v[:-1] * 0.1)])
    st = np.zeros((F, len(AgentState)))
    st[:, AgentState.X] = x0 + d * np.cos(heading)
    st[:, AgentState.Y] = y + d * np.sin(heading)
    st[:, AgentState.HEADING] = heading
    st[:, AgentState.VX] = v * np.cos(heading)
    st[:, AgentState.VY] = v * np.sin(heading)
    return st


def episode(ego, others=(), expert=None, route=("A_0", ":J_0", "B_0")) -> EpisodeContext:
    others = list(others)
    n = len(others)
    agents = AgentTracks(
        ids=np.array([f"a{i}" for i in range(n)], dtype="<U8"),
        types=np.array([o[1] for o in others], np.int8),
        length=np.array([o[2] for o in others], np.float32),
        width=np.array([o[3] for o in others], np.float32),
        states=np.stack([o[0] for o in others]) if n else np.zeros((0, len(ego), len(AgentState))),
        valid=np.ones((n, len(ego)), bool),
    )
    log = EpisodeLog(
        ego=ego,
        ego_length=4.5,
        ego_width=1.9,
        agents=agents,
        expert=ego if expert is None else expert,
        route=np.array([MAP.lane_index[r] for r in route]),
        map=MAP,
    )
    return EpisodeContext(log)


def test_boxes_overlap_known_cases():
    a = box_corners(np.zeros(2), np.array(0.0), 4.0, 2.0)
    b_far = box_corners(np.array([4.1, 0.0]), np.array(0.0), 4.0, 2.0)
    b_touch = box_corners(np.array([4.0, 0.0]), np.array(0.0), 4.0, 2.0)
    # a diamond (square at 45 deg, half-diagonal 1.414) whose lowest corner is at y = 1.09 > 1
    b_rot = box_corners(np.array([0.0, 2.5]), np.array(np.pi / 4), 2.0, 2.0)
    assert not boxes_overlap(a, b_far) and boxes_overlap(a, b_touch)
    assert not boxes_overlap(a, b_rot)
    assert boxes_overlap(a, box_corners(np.array([2.5, 1.5]), np.array(np.pi / 4), 2.0, 2.0))


def test_head_on_collision_is_at_fault():
    ego = drive(10, 0, 10.0)
    other = drive(60, 0, 10.0, heading=np.pi)
    ctx = episode(ego, [(other, AgentType.CAR, 4.5, 1.9)])
    (c,) = find_collisions(ctx)
    assert c.kind == CollisionType.ACTIVE_FRONT and c.at_fault
    assert c.frame == 23  # gap 45.5 m closed at 20 m/s: first overlap at 2.3 s (45.5 - 46 <= 0 at 2.3 s)
    assert no_ego_at_fault_collisions(ctx) == 0.0


def test_rear_ended_while_stopped_is_not_at_fault_and_counts_once():
    ego = drive(50, 0, 0.0)
    other = drive(20, 0, 10.0)  # drives through the ego: overlaps over many frames
    ctx = episode(ego, [(other, AgentType.CAR, 4.5, 1.9)])
    (c,) = find_collisions(ctx)
    assert c.kind == CollisionType.STOPPED_EGO and not c.at_fault
    assert no_ego_at_fault_collisions(ctx) == 1.0


def test_rear_ended_while_moving_is_not_at_fault():
    ctx = episode(drive(50, 0, 5.0), [(drive(20, 0, 10.0), AgentType.CAR, 4.5, 1.9)])
    (c,) = find_collisions(ctx)
    assert c.kind == CollisionType.ACTIVE_REAR and not c.at_fault


@pytest.mark.parametrize(
    ("ego_y", "other_y", "at_fault"),
    [(1.75, 3.6, True), (0.0, 1.8, False)],
    ids=["straddling-two-lanes", "within-own-lane"],
)
def test_lateral_collision_at_fault_only_between_lanes(ego_y, other_y, at_fault):
    # side by side, the other 1.5 m further back: its front is behind the ego's front bumper
    ctx = episode(drive(30, ego_y, 10.0), [(drive(28.5, other_y, 10.0), AgentType.CAR, 4.5, 1.9)])
    (c,) = find_collisions(ctx)
    assert c.kind == CollisionType.ACTIVE_LATERAL and c.at_fault == at_fault
    assert no_ego_at_fault_collisions(ctx) == (0.0 if at_fault else 1.0)


def test_collision_classes_and_thresholds():
    """One at-fault hit of a static object is allowed once (0.5), a pedestrian not at all (0)."""
    ego = drive(10, 0, 10.0)
    barrier = drive(40, 0, 0.0)
    ctx = episode(ego, [(barrier, AgentType.STATIC, 0.5, 0.5)])
    assert find_collisions(ctx)[0].kind == CollisionType.STOPPED_TRACK
    assert no_ego_at_fault_collisions(ctx) == 0.5
    ctx = episode(ego, [(barrier, AgentType.PEDESTRIAN, 0.5, 0.5)])
    assert no_ego_at_fault_collisions(ctx) == 0.0


@pytest.mark.parametrize(
    ("outside_m", "expected"),
    [(0.4, 0.0), (0.32, 0.0), (0.28, 1.0), (0.2, 1.0)],
    ids=["0.4m-off", "0.32m-off", "0.28m-off", "0.2m-off"],
)
def test_drivable_area(outside_m, expected):
    """nuPlan's threshold: a corner 0.3 m or more outside the drivable area is a violation."""
    y = -1.75 - outside_m + 1.9 / 2  # right corners outside the right boundary of A_0 by outside_m
    ctx = episode(drive(30, y, 1.0))
    assert max_corner_distance_outside(ctx) == pytest.approx(outside_m, abs=1e-6)
    assert drivable_area_compliance(ctx) == expected


def test_speed_limit_three_over_for_five_of_fifteen_seconds():
    speeds = np.where(np.arange(F) < 50, 13.9 + 3.0, 5.0)  # 50 frames (5 s) 3 m/s over 13.9 m/s
    ctx = episode(drive(5, 0, speeds))
    expected = 1 - (3.0 * 50 * 0.1) / (2.23 * 15.0)  # 0.5516
    assert speed_limit_compliance(ctx) == pytest.approx(expected, abs=1e-4)
    assert speed_limit_compliance(episode(drive(5, 0, 13.0))) == 1.0


def test_progress_ratio_known_cases():
    expert = drive(5, 0, 8.0)  # 119.2 m along A_0 -> :J_0 -> B_0
    ratio, ego_m, expert_m = progress_ratio(episode(drive(5, 0, 4.0), expert=expert))
    assert expert_m == pytest.approx(8.0 * 15, abs=0.01) and ego_m == pytest.approx(60.0, abs=0.01)
    assert ratio == pytest.approx(0.5, abs=1e-3)
    stopped = episode(drive(5, 0, 0.0), expert=expert)
    assert progress_ratio(stopped)[0] == pytest.approx(2.0 / 120.0, abs=1e-3)
    assert ego_is_making_progress(stopped) == 0.0
    both_stopped = episode(drive(5, 0, 0.0), expert=drive(5, 0, 0.0))
    assert progress_ratio(both_stopped)[0] == 1.0


def test_progress_along_a_lane_change_route():
    """A lane change onto the parallel lane does not restart the station count."""
    expert = drive(5, 0, 8.0)
    ego = drive(5, 0, 8.0)
    ego[:, AgentState.Y] = np.clip(np.arange(F) * 0.05, 0, 3.5)  # drifts onto A_1 over 7 s
    ratio, ego_m, _ = progress_ratio(episode(ego, expert=expert, route=("A_0", "A_1", ":J_1", "B_1")))
    assert ego_m == pytest.approx(120.0, abs=0.5) and ratio == pytest.approx(1.0)


def test_comfort_known_cases():
    assert ego_is_comfortable(episode(drive(5, 0, 10.0))) == 1.0
    braking = np.maximum(14.0 - 6.0 * np.arange(F) * 0.1, 0.0)  # -6 m/s^2 < -4.05
    assert ego_is_comfortable(episode(drive(5, 0, braking))) == 0.0
    gentle = np.maximum(14.0 - 1.0 * np.arange(F) * 0.1, 0.0)
    assert ego_is_comfortable(episode(drive(5, 0, gentle))) == 1.0


def test_ttc_known_cases():
    ego = drive(10, 0, 10.0)[:11]
    gap = 7.95  # bumper to bumper: closed at 10 m/s in 0.795 s -> first projected overlap at 0.8 s
    lead = drive(10 + 4.5 + gap, 0, 0.0)[:11]
    ctx = episode(ego, [(lead, AgentType.CAR, 4.5, 1.9)], expert=ego)
    ttc = time_to_collision(ctx, find_collisions(ctx))
    assert ttc[0] == pytest.approx(0.8)
    assert time_to_collision_within_bound(ctx, find_collisions(ctx)) == 0.0
    far = drive(10 + 60, 0, 0.0)[:11]
    ctx = episode(ego, [(far, AgentType.CAR, 4.5, 1.9)], expert=ego)
    assert np.all(np.isinf(time_to_collision(ctx, []))) and time_to_collision_within_bound(ctx, []) == 1.0
    behind = drive(-20, 0, 10.0)[:11]  # a follower at the same speed is never relevant
    ctx = episode(ego, [(behind, AgentType.CAR, 4.5, 1.9)], expert=ego)
    assert time_to_collision_within_bound(ctx, []) == 1.0


@pytest.mark.parametrize(
    ("speed", "expected"), [(5.0, 0.5), (8.0, 0.0), (-1.0, 1.0)], ids=["5m", "8m", "fwd"]
)
def test_driving_direction(speed, expected):
    # westbound (against A_0's direction) for the whole episode, or forwards
    ego = drive(90, 0, speed, heading=np.pi) if speed > 0 else drive(5, 0, 5.0)
    ctx = episode(ego)
    if speed > 0:
        # nuPlan sums the last n + 1 = 11 per-frame progress values (1.1 s of motion)
        assert max_wrong_way_m(ctx) == pytest.approx(speed * 1.1, abs=1e-6)
    assert driving_direction_compliance(ctx) == expected


def test_combined_score():
    metrics = dict.fromkeys(
        [
            "no_ego_at_fault_collisions",
            "drivable_area_compliance",
            "driving_direction_compliance",
            "ego_is_making_progress",
            "ego_progress",
            "time_to_collision_within_bound",
            "speed_limit_compliance",
            "ego_is_comfortable",
        ],
        1.0,
    )
    assert combine({**metrics, "ego_progress": 0.5}) == pytest.approx((5 * 0.5 + 5 + 4 + 2) / 16)
    assert combine({**metrics, "no_ego_at_fault_collisions": 0.5}) == pytest.approx(0.5)
    s = score_episode(episode(drive(5, 0, 8.0)).log)
    assert s.score == pytest.approx(1.0) and set(s.metrics) == set(metrics)


# -- nuPlan's comfort method: state accelerations, nuPlan's filters, open intervals ----------------


def circle(speed: float, radius: float, frames: int = F) -> np.ndarray:
    """(frames, S) states on a left-turning circle at constant speed [m/s] and radius [m]."""
    t = np.arange(frames) * 0.1
    w = speed / radius
    h = w * t
    st = np.zeros((frames, len(AgentState)))
    st[:, AgentState.X] = 30.0 + radius * np.sin(h)
    st[:, AgentState.Y] = radius * (1 - np.cos(h))
    st[:, AgentState.HEADING] = np.arctan2(np.sin(h), np.cos(h))
    st[:, AgentState.VX] = speed * np.cos(h)
    st[:, AgentState.VY] = speed * np.sin(h)
    return st


def with_accel(ctx: EpisodeContext, accel: np.ndarray) -> EpisodeContext:
    return EpisodeContext(EpisodeLog(**{**ctx.log.__dict__, "ego_accel": accel}))


def test_comfort_longitudinal_bound_is_open():
    """Constant braking: the state's acceleration is exactly the braking rate, and nuPlan's bound
    is an open interval (-4.05 itself is out)."""
    frames = 31  # 3 s, the ego still moving at the end
    for rate, comfortable in ((-4.0, True), (-4.05, False), (-4.1, False)):
        v = 14.0 + rate * np.arange(F) * 0.1
        ctx = episode(drive(5, 0, v)[:frames])
        s = comfort_signals(ctx)
        assert s["lon_accel"][1:] == pytest.approx(rate, abs=1e-9)
        assert ego_is_comfortable(ctx) == (1.0 if comfortable else 0.0), rate


@pytest.mark.parametrize(
    ("speed", "radius", "failing"),
    [
        (10.0, 21.0, set()),  # lat 4.76 m/s^2, yaw rate 0.48 rad/s
        (10.0, 20.0, {"lat_accel"}),  # lat v^2 / R = 5.0 > 4.89
        (2.0, 2.2, set()),  # yaw rate 0.91 rad/s
        (2.0, 2.0, {"yaw_rate"}),  # yaw rate 1.0 > 0.95, lat 2.0
    ],
)
def test_comfort_on_circles(speed, radius, failing):
    ctx = episode(circle(speed, radius, 41))
    s = comfort_signals(ctx)
    assert s["lat_accel"] == pytest.approx(speed**2 / radius, rel=1e-3)
    assert s["yaw_rate"] == pytest.approx(speed / radius, rel=1e-6)
    assert s["yaw_accel"] == pytest.approx(0.0, abs=1e-6) and s["jerk"] == pytest.approx(0.0, abs=1e-3)
    checks = comfort_checks(ctx)
    assert {k for k, ok in checks.items() if not ok} == failing
    assert ego_is_comfortable(ctx) == (0.0 if failing else 1.0)


@pytest.mark.parametrize(
    ("column", "slope", "failing"),
    [
        (AccelIndex.LON, 4.0, set()),
        (AccelIndex.LON, 5.0, {"lon_jerk"}),  # the magnitude's jerk is 5 too, under 8.37
        (AccelIndex.LAT, 8.0, set()),
        (AccelIndex.LAT, 9.0, {"jerk"}),  # lateral: only the magnitude's jerk sees it
    ],
)
def test_comfort_jerks_from_recorded_state_accelerations(column, slope, failing):
    """Recorded state accelerations are used as they are: a linear ramp has a jerk equal to its
    slope (Savitzky-Golay filters are exact on polynomials)."""
    frames = 5  # 0.4 s: the ramp stays inside the acceleration bounds
    ctx = episode(drive(5, 0, 1.0)[:frames])
    acc = np.zeros((frames, 2))
    acc[:, column] = slope * np.arange(frames) * 0.1
    ctx = with_accel(ctx, acc)
    s = comfort_signals(ctx)
    key = "lon_jerk" if column == AccelIndex.LON else "jerk"
    assert s[key] == pytest.approx(slope, rel=1e-6)
    assert {k for k, ok in comfort_checks(ctx).items() if not ok} == failing


def test_comfort_recorded_acceleration_wins_over_the_poses():
    ctx = episode(drive(5, 0, 10.0)[:21])
    assert ego_is_comfortable(ctx) == 1.0
    acc = np.zeros((21, 2))
    acc[:, AccelIndex.LON] = 2.5  # over 2.40, although the poses show constant speed
    assert comfort_checks(with_accel(ctx, acc))["lon_accel"] is False


@pytest.mark.parametrize(("alpha", "comfortable"), [(1.9, True), (2.0, False)])
def test_comfort_yaw_acceleration(alpha, comfortable):
    """Heading 0.5 alpha t^2 over 0.4 s: yaw acceleration alpha (bound 1.93), yaw rate <= 0.8."""
    frames = 5
    t = np.arange(frames) * 0.1
    ego = drive(5, 0, 1.0)[:frames]
    ego[:, AgentState.HEADING] = 0.5 * alpha * t**2
    ego[:, AgentState.VX] = np.cos(ego[:, AgentState.HEADING])
    ego[:, AgentState.VY] = np.sin(ego[:, AgentState.HEADING])
    ctx = episode(ego)
    assert comfort_signals(ctx)["yaw_accel"] == pytest.approx(alpha, rel=1e-6)
    assert comfort_checks(ctx)["yaw_accel"] is comfortable
    assert ego_is_comfortable(ctx) == (1.0 if comfortable else 0.0)


def test_episode_rejects_bad_recorded_accelerations():
    ctx = episode(drive(5, 0, 10.0)[:21])
    with pytest.raises(ValueError, match="ego_accel"):
        with_accel(ctx, np.zeros((20, 2)))
    with pytest.raises(ValueError, match="ego_accel"):
        with_accel(ctx, np.full((21, 2), np.nan))


# -- nuPlan's rear-axle convention for ahead / behind ---------------------------------------------


def test_rear_axle_default_and_position():
    ctx = episode(drive(30, 0, 10.0)[:3])
    assert ctx.log.rear_axle_to_center_m == pytest.approx(4.5 * 1.461 / 5.176)
    assert ctx.ego_rear_axle[0] == pytest.approx([30.0 - 4.5 * 1.461 / 5.176, 0.0])


def test_collision_behind_is_judged_from_the_rear_axle():
    """A track beside and behind the ego: 156.8 deg from the ego's centre (behind, as the centre
    would say) but 146 deg from its rear axle (1.27 m further back), so nuPlan calls it lateral."""
    ego = drive(30, 0, 10.0)
    other = drive(26.5, 1.5, 10.0)
    ctx = episode(ego, [(other, AgentType.CAR, 4.5, 1.9)])
    (c,) = find_collisions(ctx)
    assert c.frame == 0 and c.kind == CollisionType.ACTIVE_LATERAL
    centred = EpisodeContext(EpisodeLog(**{**ctx.log.__dict__, "rear_axle_to_center_m": 0.0}))
    assert find_collisions(centred)[0].kind == CollisionType.ACTIVE_REAR


def test_ttc_ahead_is_judged_from_the_rear_axle():
    """A track crossing from the left at 3 m/s, 32 deg off the ego's heading from its centre but
    28 deg from its rear axle: nuPlan counts it as ahead; the boxes first meet at 0.3 s."""
    ego = drive(30, 0, 10.0)[:11]
    other = drive(36.0, 3.8, 3.0, heading=-np.pi / 2)[:11]
    ctx = episode(ego, [(other, AgentType.CAR, 4.5, 1.9)])
    assert ctx.in_one_lane[0]
    assert time_to_collision(ctx, [])[0] == pytest.approx(0.3)
    centred = EpisodeContext(EpisodeLog(**{**ctx.log.__dict__, "rear_axle_to_center_m": 0.0}))
    assert time_to_collision(centred, [])[0] == np.inf


def test_a_folded_connector_keeps_its_whole_area():
    """A hairpin connector 3.2 m wide (krems :525639_1_0, shifted to the origin): its inner
    boundary folds over, so the ring left + reversed right crosses itself. Repairing the ring
    alone loses part of the lane (centreline points 0.22 and 0.17 m outside its own polygon); the
    lane's polygon must hold every centreline point."""
    import shapely

    from int2planner.metrics.closed_loop.mapgeom import lane_polygon

    centre = np.array([[0.0, 0.0], [-6.54, -2.37], [-8.64, -3.5], [-6.31, -3.37], [0.45, -2.01]])
    left = np.array([[0.55, -1.5], [-5.89, -3.83], [-7.1, -3.07], [-6.51, -1.78], [0.13, -0.44]])
    right = np.array([[-0.55, 1.5], [-7.19, -0.91], [-10.18, -3.93], [-6.11, -4.96], [0.77, -3.58]])
    ring = shapely.Polygon(np.concatenate([left, right[::-1]]))
    assert not ring.is_valid
    repaired = shapely.make_valid(ring).buffer(0)
    assert shapely.distance(repaired, shapely.points(centre)) == pytest.approx(
        [0, 0.22, 0, 0.17, 0], abs=0.01
    )
    poly = lane_polygon(left, right)
    assert np.all(shapely.distance(poly, shapely.points(centre)) < 1e-9)
    assert np.all(shapely.distance(poly, shapely.points(np.concatenate([left, right]))) < 1e-9)
    assert not poly.contains(shapely.Point(-12.0, -4.0))  # beyond the outer boundary
    # a valid ring is used as it is
    straight_left, straight_right = np.array([[0.0, 1.0], [10.0, 1.0]]), np.array([[0.0, -1.0], [10.0, -1.0]])
    assert lane_polygon(straight_left, straight_right).area == pytest.approx(20.0)
