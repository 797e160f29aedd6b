"""Known-answer tests that kill mutants of the closed-loop metrics (docs/mutation.md).

Each test pins a value that follows from the metric's definition on a hand-made scene of the
tests/scenes.py road map: lane indices A_0 = 0, A_1 = 1, :J_0 = 2, :J_1 = 3, :J_L = 4, B_0 = 5,
B_1 = 6, :J_R = 7, C_0 = 8, D_0 = 9; lanes are 3.5 m wide, A_* run x 0 -> 100 at y = 0 / 3.5.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from int2planner.geometry import Corner
from int2planner.metrics.closed_loop import EpisodeContext, EpisodeLog, score_episode
from int2planner.metrics.closed_loop import drivable_area as drivable_area_mod
from int2planner.metrics.closed_loop.collisions import (
    Collision,
    CollisionClass,
    CollisionType,
    at_fault_counts,
    find_collisions,
    no_ego_at_fault_collisions,
    overlaps,
)
from int2planner.metrics.closed_loop.comfort import (
    ComfortBounds,
    comfort_checks,
    comfort_signals,
    ego_is_comfortable,
    kinematic_accelerations,
    signals_from_states,
    within_bounds,
)
from int2planner.metrics.closed_loop.drivable_area import (
    drivable_area_compliance,
    max_corner_distance_outside,
)
from int2planner.metrics.closed_loop.driving_direction import driving_direction_compliance, max_wrong_way_m
from int2planner.metrics.closed_loop.mapgeom import (
    _CACHE,
    MapGeometry,
    driven_lanes,
    in_single_or_connected_lanes,
    map_geometry,
)
from int2planner.metrics.closed_loop.progress import (
    ego_is_making_progress,
    ego_progress_along_expert_route,
    progress_ratio,
    route_offsets,
    stations,
)
from int2planner.metrics.closed_loop.speed_limit import lane_speed_limit, overspeed, speed_limit_compliance
from int2planner.metrics.closed_loop.ttc import time_to_collision, time_to_collision_within_bound
from int2planner.scenario.containers import NUM_STATE, AgentTracks, Ragged
from int2planner.scenario.types import AgentState, AgentType, AreaKind
from scenes import road_map

MAP = road_map()
L = MAP.lane_index
CAR = AgentType.CAR
DT = 0.1


def states(x, y, heading=0.0, speed=None) -> np.ndarray:
    """(F, S) states at positions x, y (scalars or (F,)) with ``heading``; the velocity is
    ``speed`` along the heading (default: the finite-difference speed along x)."""
    x = np.atleast_1d(np.asarray(x, float))
    y = np.broadcast_to(np.asarray(y, float), x.shape)
    h = np.broadcast_to(np.asarray(heading, float), x.shape)
    if speed is None:
        speed = np.gradient(x, DT) if len(x) > 1 else np.zeros(1)
    v = np.broadcast_to(np.asarray(speed, float), x.shape)
    st = np.zeros((len(x), NUM_STATE))
    st[:, AgentState.X], st[:, AgentState.Y], st[:, AgentState.HEADING] = x, y, h
    st[:, AgentState.VX], st[:, AgentState.VY] = v * np.cos(h), v * np.sin(h)
    return st


def line(x0: float, y: float, speed, frames: int, heading: float = 0.0) -> np.ndarray:
    """(F, S) a box moving along ``heading`` from (x0, y) at per-frame speeds [m/s]."""
    v = np.broadcast_to(np.asarray(speed, float), (frames,)).copy()
    d = np.concatenate([[0.0], np.cumsum(v[:-1] * DT)])
    return states(x0 + d * np.cos(heading), y + d * np.sin(heading), heading, v)


def make_log(ego, others=(), expert=None, route=("A_0", ":J_0", "B_0"), m=MAP, valid=None, **kw):
    """An :class:`EpisodeLog`; ``others`` are (states, type, length, width)."""
    others = list(others)
    n, f = len(others), len(ego)
    agents = AgentTracks(
        ids=np.array([f"a{i}" for i in range(n)], dtype="<U8"),
        types=np.array([o[1] for o in others], np.int8),
        length=np.array([o[2] for o in others], np.float32),
        width=np.array([o[3] for o in others], np.float32),
        states=np.stack([o[0] for o in others]) if n else np.zeros((0, f, NUM_STATE)),
        valid=np.ones((n, f), bool) if valid is None else valid,
    )
    kw.setdefault("ego_length", 4.5)
    kw.setdefault("ego_width", 1.9)
    return EpisodeLog(
        ego=ego,
        agents=agents,
        expert=ego if expert is None else expert,
        route=np.array([m.lane_index[r] for r in route]),
        map=m,
        **kw,
    )


def ctx_of(*args, **kw) -> EpisodeContext:
    return EpisodeContext(make_log(*args, **kw))


def junction_map():
    """The road map with a junction area over x 100..120 and a drivable parking area given as a
    self-intersecting (bow-tie) outline, which the metrics repair into its two triangles."""
    junction = [(100.0, -12.0), (120.0, -12.0), (120.0, 16.0), (100.0, 16.0)]
    bowtie = [(0.0, -30.0), (20.0, -10.0), (20.0, -30.0), (0.0, -10.0)]
    walking = [(40.0, -30.0), (60.0, -30.0), (60.0, -10.0), (40.0, -10.0)]
    return dataclasses.replace(
        road_map(),
        area_ids=np.array(["j", "p", "w"]),
        area_kind=np.array([AreaKind.JUNCTION, AreaKind.DRIVABLE, AreaKind.WALKING_AREA], np.int8),
        area_polygons=Ragged.from_list(
            [np.array(p) for p in (junction, bowtie, walking)], np.float64, width=2
        ),
    )


# -- EpisodeLog validation -------------------------------------------------------------------------


def test_episode_log_accepts_two_frames_and_a_two_row_expert():
    ego = line(10, 0, 5.0, 2)
    log = make_log(ego, expert=line(10, 0, 5.0, 2))
    assert log.num_frames == 2 and log.duration_s == pytest.approx(0.1)


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"ego": np.zeros((3, 4))}, r"^episode\.ego: shape \(3, 4\), expected \(F, 5\)$"),
        ({"ego": np.zeros(5)}, r"^episode\.ego: shape \(5,\), expected \(F, 5\)$"),
        ({"ego": [[0.0] * 5] * 3}, r"^episode\.ego: shape None, expected \(F, 5\)$"),
        ({"ego": np.zeros((1, 5))}, r"^episode\.ego: 1 frames, expected at least 2$"),
        ({"frames": 3}, r"^episode\.agents: 3 frames, expected 4 \(as ego\)$"),
        ({"expert": np.zeros((1, 5))}, r"^episode\.expert: shape \(1, 5\), expected \(E >= 2, 5\)$"),
        ({"expert": np.zeros((4, 3))}, r"^episode\.expert: shape \(4, 3\), expected \(E >= 2, 5\)$"),
        ({"expert": np.zeros((4, 5, 1))}, r"^episode\.expert: shape \(4, 5, 1\)"),
        ({"nan": True}, r"^episode\.ego: non-finite values$"),
        ({"ego_accel": np.zeros((3, 2))}, r"^episode\.ego_accel: shape \(3, 2\), expected finite \(4, 2\)$"),
        ({"ego_accel": [[0.0, 0.0]] * 4}, r"^episode\.ego_accel: shape None, expected finite \(4, 2\)$"),
    ],
)
def test_episode_log_rejects_bad_input_with_its_message(kw, message):
    kw = dict(kw)
    ego = kw.pop("ego", line(10, 0, 5.0, 4))
    if kw.pop("nan", False):
        ego = ego.copy()
        ego[2, AgentState.X] = np.nan
    f = kw.pop("frames", len(ego) if isinstance(ego, np.ndarray) and ego.ndim == 2 else 4)
    agents = AgentTracks(
        ids=np.zeros(0, "<U8"),
        types=np.zeros(0, np.int8),
        length=np.zeros(0, np.float32),
        width=np.zeros(0, np.float32),
        states=np.zeros((0, f, NUM_STATE)),
        valid=np.zeros((0, f), bool),
    )
    args = {
        "ego_length": 4.5,
        "ego_width": 1.9,
        "route": np.array([0]),
        "map": MAP,
        "expert": line(0, 0, 1, 3),
    }
    with pytest.raises(ValueError, match=message):
        EpisodeLog(ego=ego, agents=agents, **{**args, **kw})


# -- collisions ------------------------------------------------------------------------------------


def test_overlaps_without_agents_is_an_empty_bool_array():
    hit = overlaps(ctx_of(line(10, 0, 5.0, 6)))
    assert hit.shape == (0, 6) and hit.dtype == bool


def test_collisions_are_sorted_by_frame_then_agent_and_classified():
    """Agent 0, a parked car 20 m ahead, is reached at frame 16 (at fault: a stopped track); agent
    1, driving alongside and overlapping the ego's side, collides at frame 0 (lateral, in one lane,
    not at fault)."""
    ego = line(30, 0, 10.0, 31)
    parked = line(56.3, 0, 0.0, 31)  # rear at 54.05: the ego's front (x + 2.25) passes it at x = 52
    beside = line(29.5, 1.5, 10.0, 31)  # its front 0.5 m behind the ego's bumper
    ctx = ctx_of(ego, [(parked, CAR, 4.5, 1.9), (beside, CAR, 4.5, 1.9)])
    cs = find_collisions(ctx)
    assert [(c.frame, c.agent) for c in cs] == [(0, 1), (22, 0)]
    assert [c.kind for c in cs] == [CollisionType.ACTIVE_LATERAL, CollisionType.STOPPED_TRACK]
    assert [c.at_fault for c in cs] == [False, True]
    assert no_ego_at_fault_collisions(ctx) == 0.0


@pytest.mark.parametrize(
    ("ego_speed", "track_speed", "track_type", "kind"),
    [
        (0.05, 0.0, CAR, CollisionType.STOPPED_EGO),  # 0.05 m/s is still "stopped" (<=)
        (10.0, 0.05, CAR, CollisionType.STOPPED_TRACK),  # a car at 0.05 m/s is stopped too
        (10.0, 3.0, AgentType.STATIC, CollisionType.STOPPED_TRACK),  # a static object always is
        (10.0, 3.0, CAR, CollisionType.ACTIVE_FRONT),
    ],
)
def test_collision_classification_at_the_stopped_speed(ego_speed, track_speed, track_type, kind):
    """The ego's front bumper touches a track 1 m ahead of its box at frame 0."""
    ego = line(30, 0, ego_speed, 3)
    track = line(30 + 4.5 - 0.2, 0, track_speed, 3)  # overlapping the ego's front by 0.2 m
    if ego_speed < 1:  # the track drives into the stopped ego from ahead
        track = line(30 + 4.5 - 0.2, 0, 5.0, 3, heading=np.pi)
    (c,) = find_collisions(ctx_of(ego, [(track, track_type, 4.5, 1.9)]))
    assert c.frame == 0 and c.kind == kind


def test_two_at_fault_object_collisions_score_zero():
    """Objects allow one at-fault collision (score 0.5); a second makes it 0."""
    ego = line(30, 0, 10.0, 31)
    cones = [(line(x, 0, 0.0, 31), AgentType.STATIC, 0.5, 0.5) for x in (40.0, 50.0)]
    ctx = ctx_of(ego, cones)
    cs = find_collisions(ctx)
    assert [c.at_fault for c in cs] == [True, True]
    assert at_fault_counts(ctx, cs) == {
        CollisionClass.VRU: 0,
        CollisionClass.VEHICLE: 0,
        CollisionClass.OBJECT: 2,
    }
    assert no_ego_at_fault_collisions(ctx) == 0.0
    assert no_ego_at_fault_collisions(ctx, cs[:1]) == 0.5


def test_no_ego_at_fault_collisions_scores_the_collisions_it_is_given():
    ctx = ctx_of(line(30, 0, 10.0, 5), [(line(80, 0, 0.0, 5), CAR, 4.5, 1.9)])
    assert find_collisions(ctx) == []
    assert no_ego_at_fault_collisions(ctx, [Collision(2, 0, CollisionType.ACTIVE_FRONT, True)]) == 0.0
    assert no_ego_at_fault_collisions(ctx, [Collision(2, 0, CollisionType.ACTIVE_REAR, False)]) == 1.0


# -- time to collision -----------------------------------------------------------------------------


def _parked_ahead(frames: int = 3, valid=None, far: bool = True) -> EpisodeContext:
    """Ego at 10 m/s; a parked car whose rear is 27.5 m ahead of the ego's front at frame 0, so the
    boxes first overlap after 2.8 s (28 m), 2.7 s at frame 1, ...; agent 1 (``far``) is a car far
    away, ahead (19 deg) but never in the ego's swept box."""
    ego = line(30, 0, 10.0, frames)
    others = [(line(30 + 2.25 + 27.5 + 2.25, 0, 0.0, frames), CAR, 4.5, 1.9)]
    if far:
        others.append((line(200, -60, 0.0, frames), CAR, 4.5, 1.9))
    return ctx_of(ego, others, valid=valid)


def test_ttc_to_a_parked_car_late_in_the_horizon():
    ttc = time_to_collision(_parked_ahead(), [])
    assert ttc == pytest.approx([2.8, 2.7, 2.6])
    assert time_to_collision_within_bound(_parked_ahead(), []) == 1.0


def test_ttc_is_zero_at_an_at_fault_frame_and_goes_on_after_it():
    ttc = time_to_collision(_parked_ahead(), [Collision(1, 1, CollisionType.ACTIVE_FRONT, True)])
    assert ttc == pytest.approx([2.8, 0.0, 2.6])


def test_ttc_ignores_a_track_from_its_collision_frame_on():
    ttc = time_to_collision(_parked_ahead(), [Collision(0, 0, CollisionType.ACTIVE_LATERAL, False)])
    assert np.all(np.isinf(ttc))


def test_ttc_ignores_invalid_frames_of_a_track():
    valid = np.ones((1, 3), bool)
    valid[0, :2] = False
    ttc = time_to_collision(_parked_ahead(valid=valid, far=False), [])
    assert np.isinf(ttc[0]) and np.isinf(ttc[1]) and ttc[2] == pytest.approx(2.6)


def test_ttc_to_an_oncoming_car():
    """Ego at 1 m/s, an oncoming car at 10 m/s, 35 m between their fronts at frame 0 (1.1 m less
    each frame). Relevant when the swept boxes (ego 3 m, car 30 m) meet: gap <= 33 m, from frame 2;
    a collision within 2.9 s needs gap < 31.9 m: from frame 3, at k steps with 1.1 k > gap,
    k = 32 - f. A second car just behind the first changes nothing."""
    frames = 11
    ego = line(30, 0, 1.0, frames)
    car = line(30 + 2.25 + 35 + 2.25, 0, 10.0, frames, heading=np.pi)
    second = line(30 + 2.25 + 35 + 2.25 + 6, 0.2, 10.0, frames, heading=np.pi - 0.01)
    ctx = ctx_of(ego, [(car, CAR, 4.5, 1.9)])
    expected = [np.inf, np.inf, np.inf] + [(32 - f) / 10 for f in range(3, frames)]
    assert time_to_collision(ctx, []) == pytest.approx(expected)
    ctx2 = ctx_of(ego, [(car, CAR, 4.5, 1.9), (second, CAR, 4.5, 1.9)])
    assert time_to_collision(ctx2, []) == pytest.approx(expected)


def test_ttc_not_computed_while_the_ego_is_stopped():
    """The ego stands (0.005 m/s, nuPlan's stopped speed, inclusive) for two frames, then drives at
    10 m/s towards an oncoming car 20.5 m ahead (fronts) at frame 0, which drives at 10 m/s: gap
    18.499 m at frame 2 (closing 2 m per step: 1.0 s), 16.499 m at frame 3 (0.9 s)."""
    ego = line(30, 0, [0.005, 0.005, 10.0, 10.0], 4)
    car = line(30 + 2.25 + 20.5 + 2.25, 0, 10.0, 4, heading=np.pi)
    ttc = time_to_collision(ctx_of(ego, [(car, CAR, 4.5, 1.9)]), [])
    assert ttc == pytest.approx([np.inf, np.inf, 1.0, 0.9])


@pytest.mark.parametrize(("x", "y"), [(105.0, 0.0), (50.0, 1.75)])
def test_ttc_counts_tracks_beside_the_ego_between_lanes_or_in_a_junction(x, y):
    """A car 38.6 deg off the ego's heading (from its rear axle), driving south at 5 m/s towards
    the ego's path: counted while the ego is in a junction (x = 105) or between lanes (y = 1.75),
    not while in one lane outside junctions. The boxes meet at 0.4 s (y: 5 - 0.5 k - 2.25 <= 0.95)."""
    m = junction_map()
    ego = line(x, y, 10.0, 2)
    car = line(x + 5, y + 5, 5.0, 2, heading=-np.pi / 2)
    ctx = ctx_of(ego, [(car, CAR, 4.5, 1.9)], m=m)
    in_junction = bool(ctx.geom.in_junction(ego[:1, :2])[0])
    assert in_junction == (x > 100) and bool(ctx.in_one_lane[0]) == (x > 100)
    assert time_to_collision(ctx, [])[0] == pytest.approx(0.4)
    inside = ctx_of(line(30, 0, 10.0, 2), [(line(35, 5, 5.0, 2, heading=-np.pi / 2), CAR, 4.5, 1.9)], m=m)
    assert np.isinf(time_to_collision(inside, [])[0])


# -- comfort ---------------------------------------------------------------------------------------


def test_comfort_signals_of_the_shortest_episodes():
    """2 frames: the yaw rate is the one difference quotient, the yaw acceleration 0 (too short);
    3 frames of heading 0.5 alpha t^2: the quadratic fit gives yaw rate alpha t and acceleration
    alpha exactly."""
    two = states([10.0, 10.1], 0.0, [0.0, 0.05], 1.0)
    s2 = comfort_signals(ctx_of(two))
    assert s2["yaw_rate"] == pytest.approx([0.5, 0.5]) and s2["yaw_accel"].tolist() == [0.0, 0.0]
    alpha, t = 1.5, np.arange(3) * DT
    three = states([10.0, 10.1, 10.2], 0.0, 0.5 * alpha * t**2, 1.0)
    s3 = comfort_signals(ctx_of(three))
    assert s3["yaw_rate"] == pytest.approx(alpha * t, abs=1e-8)
    assert s3["yaw_accel"] == pytest.approx([alpha] * 3, abs=1e-8)


def test_kinematic_accelerations_vectorised_over_rows():
    """Row 0: speed 1 + 2 t, heading 0.1 t (lon 2, lat v x 0.1); row 1: speed steps 0.1, 0.2, 0.3,
    0.4 m (lon 1, 2, 3, 4 from frame 1, frame 0 repeating frame 1), heading 0."""
    t = np.arange(5) * DT
    speed = np.stack([1 + 2 * t, [1.0, 1.1, 1.3, 1.6, 2.0]])
    heading = np.stack([0.1 * t, np.zeros(5)])
    acc = kinematic_accelerations(heading, speed, DT)
    assert acc.shape == (2, 5, 2)
    assert acc[0, :, 0] == pytest.approx([2.0] * 5) and acc[0, :, 1] == pytest.approx(0.1 * speed[0])
    assert acc[1, :, 0] == pytest.approx([1.0, 1.0, 2.0, 3.0, 4.0]) and acc[1, :, 1] == pytest.approx(
        [0.0] * 5
    )


def _savgol_reference(x: np.ndarray, window: int, order: int, deriv: int) -> np.ndarray:
    """Savitzky-Golay by explicit least squares, as scipy's ``savgol_filter`` (mode "interp")
    defines it: frame f gets the fit over frames f - (window - 1) // 2 .. evaluated at f (odd
    window) or half a frame later (even window: the window's centre); the first / last window // 2
    frames are evaluated on the fit over the first / last ``window`` frames."""
    P = np.polynomial.polynomial
    n, half = len(x), window // 2

    def fit(start: int) -> np.ndarray:
        return P.polyder(
            P.polyfit(np.arange(start, start + window) * DT, x[start : start + window], order), deriv
        )

    out = np.empty(n)
    for f in range(n):
        if f < half:
            out[f] = P.polyval(f * DT, fit(0))
        elif f >= n - half:
            out[f] = P.polyval(f * DT, fit(n - window))
        else:
            at = f + (0.5 if window % 2 == 0 else 0.0)
            out[f] = P.polyval(at * DT, fit(f - (window - 1) // 2))
    return out


def test_comfort_signals_are_nuplans_least_squares_fits():
    """Every signal is a local least-squares fit (nuPlan's scipy calls): accelerations smoothed by
    order-2 fits over 8 frames, jerks the slopes of order-2 fits over 15 frames of the smoothed
    (8-decimal) accelerations, yaw rate / acceleration the derivatives of order 2 / 3 fits over 5
    frames of the heading. Cubic accelerations and a quartic heading tell the orders apart."""
    f_count = 40
    t = np.arange(f_count) * DT
    x = 0.5 + 0.2 * t**3
    acc = np.stack([x, 0.5 * x], axis=-1)
    heading = 0.05 * t**4
    s = signals_from_states(heading, acc, DT)
    lon = np.round(_savgol_reference(x, 8, 2, 0), 8)
    lat = np.round(_savgol_reference(0.5 * x, 8, 2, 0), 8)
    mag = np.round(_savgol_reference(np.hypot(x, 0.5 * x), 8, 2, 0), 8)
    assert s["lon_accel"] == pytest.approx(lon, abs=1e-8) and s["lat_accel"] == pytest.approx(lat, abs=1e-8)
    assert s["lon_jerk"] == pytest.approx(_savgol_reference(lon, 15, 2, 1), abs=1e-6)
    assert s["jerk"] == pytest.approx(_savgol_reference(mag, 15, 2, 1), abs=1e-6)
    assert s["yaw_rate"] == pytest.approx(_savgol_reference(heading, 5, 2, 1), abs=1e-7)
    assert s["yaw_accel"] == pytest.approx(_savgol_reference(heading, 5, 3, 2), abs=1e-7)


def test_kinematic_accelerations_of_integer_speeds_are_not_truncated():
    acc = kinematic_accelerations(np.zeros(3), np.array([0, 1, 3]), 0.3)
    assert acc[:, 0] == pytest.approx([1 / 0.3, 1 / 0.3, 2 / 0.3])


def test_comfort_upper_bound_is_open_and_bounds_are_used():
    ctx = ctx_of(line(10, 0, 10.0, 21))
    acc = np.zeros((21, 2))
    acc[:, 0] = 2.40

    def with_accel(a):
        return EpisodeContext(EpisodeLog(**{**ctx.log.__dict__, "ego_accel": a}))

    assert comfort_checks(with_accel(acc))["lon_accel"] is False  # 2.40 itself is out
    assert comfort_checks(with_accel(acc - 0.01))["lon_accel"] is True
    loose = ComfortBounds(max_lon_accel=3.0)
    assert ego_is_comfortable(with_accel(acc)) == 0.0
    assert ego_is_comfortable(with_accel(acc), loose) == 1.0
    assert all(comfort_checks(with_accel(acc), loose).values())


def test_within_bounds_per_row():
    sig = {
        k: np.zeros((2, 5)) for k in ("lon_accel", "lat_accel", "yaw_rate", "yaw_accel", "lon_jerk", "jerk")
    }
    sig["lon_accel"][1, 3] = 3.0
    ok = within_bounds(sig)
    assert ok["lon_accel"].tolist() == [True, False] and ok["jerk"].tolist() == [True, True]


# -- progress --------------------------------------------------------------------------------------


def test_route_offsets_with_a_lane_change_at_the_end():
    geom = map_geometry(MAP)
    route = np.array([L["A_0"], L[":J_0"], L["B_0"], L["B_1"]])
    assert route_offsets(geom, route) == pytest.approx([0.0, 100.0, 120.0, 120.0])


def test_station_search_window_follows_the_route():
    """Stations are searched on the route lanes from one before to three after the current one,
    and the current one never moves back. Route C_0, D_0, A_1, :J_L, B_0, A_0 (offsets 0, 100,
    200, 300, 300 + |:J_L|, 400 + |:J_L|). Frame 0 on B_0: outside the first window (C_0 .. :J_L),
    whose nearest lane is D_0 (its start, 41.2 m away): 100. Frame 1, same point, window up to B_0:
    off(B_0) + 30. Frame 2, 0.5 m outside the middle of :J_L: off(:J_L) + |:J_L| / 2, the current
    lane stays B_0. Frame 3 on A_1 (50, 3.5): A_1 is out of the window (:J_L .. A_0), A_0 is 3.5 m
    away: off(A_0) + 50."""
    geom = map_geometry(MAP)
    route = np.array([L[k] for k in ("C_0", "D_0", "A_1", ":J_L", "B_0", "A_0")])
    jl = float(MAP.lane_length[L[":J_L"]])
    a = -np.pi / 4
    xy = np.array(
        [[150.0, 0.0], [150.0, 0.0], [100 + 10.5 * np.cos(a), 13.5 + 10.5 * np.sin(a)], [50.0, 3.5]]
    )
    expected = [100.0, 300 + jl + 30, 300 + jl / 2, 400 + jl + 50]
    assert stations(geom, route, xy) == pytest.approx(expected, abs=1e-6)


def _along_a0(x0: float, x1: float, frames: int = 11) -> np.ndarray:
    return states(np.linspace(x0, x1, frames), 0.0, 0.0, 1.0)


@pytest.mark.parametrize(
    ("ego_x1", "ratio", "making"),
    [
        (5.0, 0.0, 0.0),  # 5 m backwards: below -2 m
        (8.0, 0.1, 0.0),  # exactly 2 m backwards: not below -2 m, max(-2, 2) / 20
        (11.0, 0.1, 0.0),  # 1 m: max(1, 2) / 20
        (14.0, 0.2, 1.0),  # 4 / 20 = 0.2: making progress (>= 0.2)
        (50.0, 1.0, 1.0),  # 40 m, twice the expert: capped at 1
    ],
)
def test_progress_ratio_known_cases(ego_x1, ratio, making):
    ctx = ctx_of(_along_a0(10.0, ego_x1), expert=_along_a0(10.0, 30.0))
    r, ego_m, expert_m = progress_ratio(ctx)
    assert (r, ego_m, expert_m) == pytest.approx((ratio, ego_x1 - 10.0, 20.0))
    assert ego_progress_along_expert_route(ctx) == pytest.approx(ratio)
    assert ego_is_making_progress(ctx) == making
    assert score_episode(ctx.log).metrics["ego_is_making_progress"] == making


# -- driving direction -----------------------------------------------------------------------------


def test_no_wrong_way_driving_forward():
    assert max_wrong_way_m(ctx_of(line(10, 0, 10.0, 31))) == 0.0


def test_wrong_way_after_an_off_lane_start():
    """Five frames off every lane, then 15 frames backwards at 0.5 m per frame on A_0: 11 values of
    0.5 m in the worst 1 s window."""
    x = np.concatenate([[50.0] * 5, 60.0 - 0.5 * np.arange(16)])
    y = np.concatenate([[-10.0] * 5, [0.0] * 16])
    ctx = ctx_of(states(x, y, 0.0, 5.0))
    assert ctx.ego_lane[:5].tolist() == [-1] * 5
    assert max_wrong_way_m(ctx) == pytest.approx(5.5)
    assert driving_direction_compliance(ctx) == 0.5


def test_wrong_way_across_a_lane_boundary():
    """Backwards from B_0 into :J_0, 0.5 m per frame over 11 frames: the frame entering :J_0
    counts 0, so the 1 s window holds 9 x 0.5 m."""
    ctx = ctx_of(states(124.75 - 0.5 * np.arange(11), 0.0, 0.0, 5.0))
    assert ctx.ego_lane.tolist() == [L["B_0"]] * 10 + [L[":J_0"]]
    assert max_wrong_way_m(ctx) == pytest.approx(4.5, abs=1e-9)


@pytest.mark.parametrize(("step", "expected"), [(0.25, 0.5), (0.75, 0.0)])
def test_driving_direction_thresholds_are_inclusive(step, expected):
    """Exactly 2 m backwards (8 x 0.25) is not compliant any more, exactly 6 m (8 x 0.75) scores 0."""
    x = 20.0 - step * np.minimum(np.arange(11), 8)
    ctx = ctx_of(states(x, 0.0, 0.0, 1.0))
    assert max_wrong_way_m(ctx) == 8 * step
    assert driving_direction_compliance(ctx) == expected


# -- speed limit -----------------------------------------------------------------------------------


def _limits_map():
    """A_0 10 m/s, :J_0 8 (connector between A_0 and B_0 at 15: 15), :J_R NaN, D_0 NaN, :J_L 7
    between A_1 and C_0 (both NaN: its own 7), B_0 15."""
    m = road_map()
    lim = np.full(m.num_lanes, 13.9, np.float32)
    for k, v in {
        "A_0": 10,
        ":J_0": 8,
        "B_0": 15,
        ":J_R": np.nan,
        "D_0": np.nan,
        ":J_L": 7,
        "A_1": np.nan,
    }.items():
        lim[m.lane_index[k]] = v
    lim[m.lane_index["C_0"]] = np.nan
    return dataclasses.replace(m, speed_limit=lim)


def test_lane_speed_limits_of_lanes_and_connectors():
    m = _limits_map()
    ctx = ctx_of(line(20, 0, 10.0, 3), m=m)
    got = {k: lane_speed_limit(ctx, m.lane_index[k]) for k in ("A_0", ":J_0", ":J_L", ":J_R")}
    assert got == {"A_0": 10.0, ":J_0": 15.0, ":J_L": 7.0, ":J_R": 10.0}
    assert np.isnan(lane_speed_limit(ctx, -1))


def test_half_a_metre_per_second_over_and_a_short_episode():
    """0.5 s on A_0 (limit 10) at 11.115 m/s: 6 frames x 1.115 m/s x 0.1 s / (2.23 m/s x 0.5 s) =
    0.6 of the allowance."""
    m = _limits_map()
    assert overspeed(ctx_of(line(20, 0, 10.5, 3), m=m)) == pytest.approx([0.5] * 3)
    assert speed_limit_compliance(ctx_of(line(20, 0, 11.115, 6), m=m)) == pytest.approx(0.4)


def test_an_episode_without_duration_complies_with_the_speed_limit():
    log = make_log(line(20, 0, 30.0, 3), dt=0.0)
    assert log.duration_s == 0.0 and speed_limit_compliance(EpisodeContext(log)) == 1.0


# -- drivable area ---------------------------------------------------------------------------------


def test_drivable_area_threshold_is_inclusive(monkeypatch):
    """A 2 m wide ego centred at y = -1 has its right corners at y = -2, 0.25 m outside A_0."""
    ego = line(20, -1.0, 5.0, 3)
    ctx = ctx_of(ego, ego_width=2.0)
    assert max_corner_distance_outside(ctx) == 0.25
    monkeypatch.setattr(drivable_area_mod, "MAX_VIOLATION_M", 0.25)
    assert drivable_area_compliance(ctx) == 0.0


# -- the combined score's details ------------------------------------------------------------------


def test_score_episode_details_of_an_at_fault_collision():
    ego = line(30, 0, 10.0, 31)
    parked = line(56.3, 0, 0.0, 31)
    s = score_episode(make_log(ego, [(parked, CAR, 4.5, 1.9)]))
    assert s.metrics["no_ego_at_fault_collisions"] == 0.0 and s.score == 0.0
    assert s.details == pytest.approx(
        {
            "collisions": 1.0,
            "at_fault_collisions": 1.0,
            "ego_progress_m": 30.0,
            "expert_progress_m": 30.0,
            "min_ttc_s": 0.0,
            "max_corner_outside_m": 0.0,
        }
    )
    free = score_episode(make_log(ego, [(line(200, -60, 0.0, 31), CAR, 4.5, 1.9)]))
    assert free.details["min_ttc_s"] == np.inf and free.details["collisions"] == 0.0


# -- map geometry ----------------------------------------------------------------------------------


def test_map_geometry_is_cached_per_map_object():
    _CACHE.clear()  # earlier tests may have filled the cache to its limit
    m1, m2 = road_map(), road_map()
    g1 = map_geometry(m1)
    g2 = map_geometry(m2)
    assert g1.map is m1 and g2.map is m2 and g1 is not g2
    assert map_geometry(m1) is g1 and map_geometry(m2) is g2


def test_map_geometry_cache_holds_nine_maps():
    _CACHE.clear()
    maps = [road_map() for _ in range(10)]
    for m in maps[:9]:
        map_geometry(m)
    assert len(_CACHE) == 9
    map_geometry(maps[9])
    assert len(_CACHE) == 1


def test_junction_and_drivable_areas():
    geom = MapGeometry(junction_map())
    pts = np.array([[110.0, 0.0], [90.0, 0.0], [110.0, 15.0], [130.0, 0.0]])
    assert geom.in_junction(pts).tolist() == [True, False, True, False]
    assert geom.in_junction(np.full((2, 3, 2), 110.0)).shape == (2, 3)
    # inside a lobe of the repaired bow-tie: drivable; between the lobes: 8 / sqrt(2) m out
    # (from the edge x + y = -10); the walking area is not drivable (10 m from A_0)
    assert geom.distance_outside(np.array([[2.0, -20.0], [18.0, -20.0]])).tolist() == [0.0, 0.0]
    assert geom.distance_outside(np.array([[10.0, -12.0]]))[0] == pytest.approx(4 * np.sqrt(2))
    assert geom.distance_outside(np.array([[50.0, -11.75]]))[0] == pytest.approx(10.0)
    assert geom.distance_outside(np.zeros((2, 3, 2))).shape == (2, 3)
    assert MapGeometry(MAP).in_junction(pts).tolist() == [False] * 4  # no areas: no junction


def test_lanes_containing_uses_the_polygons_not_their_boxes():
    """(101, 12) is inside the bounding box of the left-turn connector :J_L but far from the lane."""
    geom = map_geometry(MAP)
    assert geom.lanes_containing(np.array([[101.0, 12.0], [50.0, 0.0]])) == [set(), {L["A_0"]}]


def test_lane_heading_at():
    geom = map_geometry(MAP)
    assert geom.lane_heading_at(L["C_0"], np.array([110.0, 50.0])) == pytest.approx(np.pi / 2)
    assert geom.lane_heading_at(L["A_0"], np.array([0.2, 0.0])) == pytest.approx(0.0)
    # a vertex of the left turn's polyline (at -45 deg on the circle): the tangent is 45 deg
    v = np.array([100 + 10 * np.cos(-np.pi / 4), 13.5 + 10 * np.sin(-np.pi / 4)])
    assert geom.lane_heading_at(L[":J_L"], v) == pytest.approx(np.pi / 4, abs=1e-9)


def test_connected_lanes():
    geom = map_geometry(MAP)
    assert geom.connected(L["A_0"], L[":J_0"]) and geom.connected(L[":J_0"], L["A_0"])
    assert not geom.connected(L["A_0"], L["B_0"]) and not geom.connected(L["A_0"], L["A_1"])


def test_driven_lanes_pick_by_heading_and_reset_off_lane():
    geom = map_geometry(MAP)
    # (105, -1) lies in :J_0 (heading 0) and :J_R (heading -0.51 there)
    p = np.array([[105.0, -1.0]])
    assert driven_lanes(geom, p, np.array([-0.5])).tolist() == [L[":J_R"]]
    assert driven_lanes(geom, p, np.array([0.0])).tolist() == [L[":J_0"]]
    # (100, 3.5) is on A_1, :J_1 and :J_L; heading 0.3 is closest to :J_L's start (0.079)
    q = np.array([[100.0, 3.5]])
    assert driven_lanes(geom, q, np.array([0.3])).tolist() == [L[":J_L"]]
    off_then_on = np.array([[50.0, -10.0], [100.0, 3.5], [100.5, 3.6]])
    assert driven_lanes(geom, off_then_on, np.array([0.0, 0.3, 0.0])).tolist() == [-1, L[":J_L"], L[":J_L"]]


def _box(front: float, rear: float, fl: float, rl: float, rr: float, fr: float) -> np.ndarray:
    c = np.zeros((4, 2))
    c[Corner.FRONT_LEFT] = (front, fl)
    c[Corner.REAR_LEFT] = (rear, rl)
    c[Corner.REAR_RIGHT] = (rear, rr)
    c[Corner.FRONT_RIGHT] = (front, fr)
    return c


def test_in_single_or_connected_lanes_frame_by_frame():
    geom = map_geometry(MAP)
    corners = np.stack(
        [
            _box(55, 50, 0.5, 0.5, -0.5, -0.5),  # in A_0
            _box(55, 50, 0.5, 0.5, -0.5, -0.5),  # in A_0
            _box(55, 50, 3.0, 3.0, 0.0, 0.0),  # left corners in A_1, right ones in A_0
            _box(55, 50, -10.0, -10.0, -11.0, -11.0),  # off the road
            _box(55, 50, 0.5, 0.5, -0.5, -0.5),  # in A_0
            _box(101, 95, 3.0, 0.5, -0.5, 0.0),  # rear in A_0; front left in :J_1 / :J_L, right in :J_0
            _box(101, 95, 0.5, 3.0, 0.0, -0.5),  # rear left in A_1, right in A_0; front in :J_0
            _box(101, 95, 0.5, 0.5, -0.5, -0.5),  # rear in A_0, front in its successor :J_0
        ]
    )
    got = in_single_or_connected_lanes(geom, corners)
    assert got.dtype == bool
    assert got.tolist() == [True, True, False, False, True, False, False, True]
