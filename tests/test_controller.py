"""Known-answer tests of the kinematic bicycle and the LQR tracker."""

from __future__ import annotations

import numpy as np
import pytest

from int2planner.dynamics import (
    EgoStateIndex as E,
)
from int2planner.dynamics import (
    KinematicBicycle,
    LQRTracker,
    VehicleParams,
    fit_reference,
    state_from_kinematics,
    track,
)
from int2planner.geometry import wrap_angle

DT = 0.1


def _state(x=0.0, y=0.0, h=0.0, v=0.0, steer=0.0) -> np.ndarray:
    s = np.zeros((1, len(E)))
    s[0, [E.X, E.Y, E.HEADING, E.SPEED, E.STEER]] = [x, y, h, v, steer]
    return s


def _circle_reference(radius: float, speed: float, steps: int) -> np.ndarray:
    """(1, steps, 3) poses on a circle centred (0, radius), starting at the origin heading east."""
    t = np.arange(1, steps + 1) * DT
    ang = -np.pi / 2 + speed / radius * t
    return np.stack(
        [radius * np.cos(ang), radius + radius * np.sin(ang), wrap_angle(speed / radius * t)], -1
    )[None]


def test_straight_line_is_tracked_exactly():
    v = 8.0
    s = np.arange(1, 100) * DT * v
    ref = np.stack([s, np.zeros_like(s), np.zeros_like(s)], -1)[None]
    out = track(_state(v=v), ref, 80)
    np.testing.assert_allclose(out[0, :, :2], ref[0, :80, :2], atol=1e-9)
    np.testing.assert_allclose(out[0, :, E.SPEED], v, atol=1e-9)


@pytest.mark.parametrize("steer0", [np.arctan(2.7 / 20.0), 0.0], ids=["steer-ff", "steer-zero"])
def test_circle_r20_at_8mps_small_lateral_error(steer0):
    radius, v = 20.0, 8.0
    ref = _circle_reference(radius, v, 200)
    out = track(_state(v=v, steer=steer0), ref, 150)
    lateral = np.linalg.norm(out[0, :, :2] - [0.0, radius], axis=1) - radius
    assert np.abs(lateral).max() < 0.3
    assert np.abs(lateral[30:]).max() < 0.05  # after 3 s of settling
    along = np.linalg.norm(out[0, 50:, :2] - ref[0, 50:150, :2], axis=1)
    assert along.max() < 0.1


def test_converges_from_offset_start():
    ref = _circle_reference(20.0, 8.0, 200)
    out = track(_state(y=1.0, h=0.1, v=6.0), ref, 150)
    lateral = np.linalg.norm(out[0, :, :2] - [0.0, 20.0], axis=1) - 20.0
    assert abs(lateral[0]) > 0.8
    assert np.abs(lateral[100:]).max() < 0.05
    assert abs(out[0, -1, E.SPEED] - 8.0) < 0.1


def test_stops_at_the_end_of_a_braking_reference():
    # 8 m/s braking at 2 m/s^2: stops after 4 s at x = 16 m, then stays
    t = np.arange(1, 81) * DT
    tc = np.minimum(t, 4.0)
    x = 8.0 * tc - 0.5 * 2.0 * tc**2
    ref = np.stack([x, np.zeros_like(x), np.zeros_like(x)], -1)[None]
    out = track(_state(v=8.0), ref, 80)
    assert abs(out[0, -1, E.X] - 16.0) < 0.3
    assert out[0, -1, E.SPEED] < 0.05
    assert np.all(np.diff(out[0, :, E.X]) >= -1e-12)  # never reverses


def test_bicycle_constant_steer_is_a_circle_of_radius_l_over_tan():
    p = VehicleParams()
    steer = 0.2
    radius = p.wheel_base_m / np.tan(steer)
    model = KinematicBicycle(p)
    s = _state(v=5.0, steer=steer)
    pts = []
    for _ in range(100):
        s = model.step(s, 0.0, 0.0)
        pts.append(s[0, :2].copy())
    r = np.linalg.norm(np.array(pts) - [0.0, radius], axis=1)
    np.testing.assert_allclose(r, radius, atol=1e-9)


def test_bicycle_limits():
    p = VehicleParams()
    model = KinematicBicycle(p)
    s = model.step(
        np.repeat(_state(v=10.0), 3, 0), np.array([100.0, -100.0, 0.0]), np.array([5.0, -5.0, 0.0])
    )
    np.testing.assert_allclose(s[:, E.SPEED], [10.0 + p.max_accel * DT, 10.0 + p.max_decel * DT, 10.0])
    np.testing.assert_allclose(s[:, E.STEER], [p.max_steer_rate * DT, -p.max_steer_rate * DT, 0.0])
    # jerk: from 0 m/s^2 the acceleration can rise by max_jerk * dt per step
    s2 = model.step(_state(v=10.0), np.array([3.0]), np.array([0.0]), prev_accel=np.array([0.0]))
    np.testing.assert_allclose(s2[0, E.SPEED], 10.0 + p.max_jerk * DT * DT)
    # no reversing, steering saturates
    s3 = _state(v=0.2, steer=p.max_steer_rad)
    s3 = model.step(s3, np.array([-6.0]), np.array([1.0]))
    assert s3[0, E.SPEED] == 0.0 and s3[0, E.STEER] == pytest.approx(p.max_steer_rad)


def test_batch_rows_are_independent():
    ref_c = _circle_reference(20.0, 8.0, 60)
    s = np.arange(1, 61) * DT * 8.0
    ref_s = np.stack([s, np.zeros_like(s), np.zeros_like(s)], -1)[None]
    both = track(np.concatenate([_state(v=8.0), _state(v=8.0)]), np.concatenate([ref_c, ref_s]), 40)
    np.testing.assert_allclose(both[0], track(_state(v=8.0), ref_c, 40)[0])
    np.testing.assert_allclose(both[1], track(_state(v=8.0), ref_s, 40)[0])


def test_state_from_kinematics_inverts_yaw_rate():
    p = VehicleParams()
    s = state_from_kinematics(1.0, 2.0, 0.5, 8.0, 8.0 / 20.0, p)
    assert s.shape == (1, len(E))
    assert s[0, E.STEER] == pytest.approx(np.arctan(p.wheel_base_m / 20.0))


@pytest.mark.parametrize(
    ("state", "ref"),
    [
        (np.zeros((1, 4)), np.zeros((1, 5, 3))),
        (np.zeros((1, 5)), np.zeros((2, 5, 3))),
        (np.zeros((1, 5)), np.zeros((1, 1, 3))),
    ],
    ids=["state-columns", "batch-mismatch", "one-pose"],
)
def test_bad_shapes_raise(state, ref):
    with pytest.raises(ValueError, match="state|reference"):
        LQRTracker().control(state, ref)


def test_params_checked():
    with pytest.raises(ValueError, match="max_decel"):
        VehicleParams(max_decel=1.0)


def _replanned(v: float, sig_lon: float, sig_lat: float, sig_head: float, seed: int = 0, steps: int = 40):
    """Closed loop on a straight road: every 0.1 s a fresh 8 s plan at ``v`` [m/s] from where the
    jitter-free plan is now, each point off by N(0, sig) along [m], across [m] and in heading
    [rad], as a learned planner's are. Returns the largest distance [m] of the ego from the
    jitter-free plan and the largest speed error [m/s] over ``steps`` steps."""
    rng = np.random.default_rng(seed)
    tracker = LQRTracker()
    state = _state(v=v)
    t = np.arange(1, 81) * DT
    err, dv = 0.0, 0.0
    for k in range(steps):
        x = v * (k * DT + t) + rng.normal(0.0, sig_lon, 80)
        ref = np.stack([x, rng.normal(0.0, sig_lat, 80), rng.normal(0.0, sig_head, 80)], -1)[None]
        state = track(state, ref, 1, tracker=tracker)[:, 0]
        err = max(err, float(np.hypot(state[0, E.X] - v * (k + 1) * DT, state[0, E.Y])))
        dv = max(dv, abs(float(state[0, E.SPEED]) - v))
    return err, dv


@pytest.mark.parametrize("v", [0.0, 0.5, 1.0, 2.0])
@pytest.mark.parametrize("seed", [0, 1])
def test_longitudinal_jitter_at_low_speed_is_not_speed(v, seed):
    """0.25 m of jitter along the track: summed point distances would read it as 2-3 m/s (a stopped
    ego was driven to 1.8 m/s); the fitted profile keeps the ego on the jitter-free plan."""
    err, dv = _replanned(v, 0.25, 0.0, 0.0, seed)
    assert err < 0.2 and dv < 0.3, (err, dv)


@pytest.mark.parametrize("v", [10.0, 15.0, 20.0])
@pytest.mark.parametrize(
    ("sig_lat", "sig_head"), [(0.05, 0.0), (0.0, 0.05), (0.13, 0.05)], ids=["lateral", "heading", "both"]
)
def test_lateral_and_heading_jitter_at_speed_does_not_steer(v, sig_lat, sig_head):
    """5-13 cm lateral and 3 degrees heading jitter at 10-20 m/s: differentiated headings made
    the ego drift 5.85 m sideways in 3 s; it must stay within 0.2 m of the plan over 4 s."""
    err, dv = _replanned(v, 0.13, sig_lat, sig_head)
    assert err < 0.2 and dv < 0.3, (err, dv)


def test_jittery_circle_is_tracked():
    """A replanned 8 m/s circle of radius 20 m with 0.1 m jitter in every direction."""
    rng = np.random.default_rng(3)
    radius, v = 20.0, 8.0
    state = _state(v=v, steer=np.arctan(2.7 / radius))
    tracker = LQRTracker()
    worst = 0.0
    for k in range(60):
        ref = _circle_reference(radius, v, 80 + k)[:, k:].copy()
        ref[0, :, :2] += rng.normal(0.0, 0.1, (80, 2))
        ref[0, :, 2] += rng.normal(0.0, 0.03, 80)
        state = track(state, ref, 1, tracker=tracker)[:, 0]
        worst = max(worst, abs(float(np.linalg.norm(state[0, :2] - [0.0, radius])) - radius))
    assert worst < 0.2


def test_fit_is_exact_on_constant_acceleration_and_reads_curvature():
    t = np.arange(1, 81) * DT
    x = 5.0 * t + 0.5 * 1.5 * t**2
    prof = fit_reference(np.stack([x, np.zeros_like(x), np.zeros_like(x)], -1)[None])
    np.testing.assert_allclose(prof.speed[0, 1:-1], 5.0 + 1.5 * t[1:-1], atol=1e-6)
    np.testing.assert_allclose(prof.accel[0, 2:-2], 1.5, atol=1e-6)
    np.testing.assert_allclose(prof.progress[0], x - x[0], atol=1e-6)
    circle = fit_reference(_circle_reference(20.0, 8.0, 80))
    np.testing.assert_allclose(circle.curvature[0, 10:-10], 1 / 20.0, rtol=0.02)


def test_hard_braking_is_kept_by_the_fit():
    """A stop at 5 m/s^2 from 12 m/s (2.4 s, 14.4 m) survives the jerk penalty: the ego stops
    within 0.3 m of the plan's stop."""
    t = np.arange(1, 81) * DT
    tc = np.minimum(t, 2.4)
    x = 12.0 * tc - 2.5 * tc**2
    out = track(_state(v=12.0), np.stack([x, np.zeros_like(x), np.zeros_like(x)], -1)[None], 60)
    assert abs(out[0, -1, E.X] - 14.4) < 0.3
    assert out[0, -1, E.SPEED] < 0.05


@pytest.mark.parametrize(
    ("v0", "a0", "jerk"), [(0.5, 0.0, 0.5), (0.0, 0.0, 1.0), (10.0, -3.0, 0.0), (8.0, 1.0, -0.6)]
)
def test_the_fit_reads_a_plans_present_speed_and_acceleration_exactly(v0, a0, jerk):
    # row 0, which the tracker reads, and the present derived from it (0.1 s before): exact on
    # polynomials up to constant jerk. Before (a jerk penalty, derivatives at the fit's edge) the
    # gentle start from 0.5 m/s read 0.42 m/s now and the -3 m/s^2 stop -1.5 m/s^2
    t = np.arange(1, 81) * DT
    x = v0 * t + 0.5 * a0 * t**2 + jerk * t**3 / 6
    prof = fit_reference(np.stack([x, np.zeros_like(x), np.zeros_like(x)], -1)[None])
    k = slice(0, 60)  # the plan's end is an edge of the fit, its start no longer is
    # central differences of a cubic: exact but for jerk x dt^2 / 6 (1.7e-3 m/s at 1 m/s^3)
    np.testing.assert_allclose(prof.speed[0, k], (v0 + a0 * t + 0.5 * jerk * t**2)[k], atol=2e-3)
    np.testing.assert_allclose(prof.accel[0, k], (a0 + jerk * t)[k], atol=1e-4)


def test_a_slow_ego_replanned_every_step_follows_a_gently_accelerating_plan():
    # receding horizon: every 0.1 s a new plan from the ego's present speed and acceleration that
    # ramps the acceleration up at 0.5 m/s^3 (a jerk-limited start, as Int2Planner*'s fit makes).
    # The ego must speed up as the plans say, not creep at its present speed (it did: 0.50 ->
    # 0.52 m/s in 4 s, the tracker reading each plan's present speed 0.08 m/s too low)
    t = np.arange(1, 81) * DT
    model = KinematicBicycle(VehicleParams())
    tracker = LQRTracker()
    state, accel = _state(v=0.5), 0.0
    for _ in range(40):
        v0 = state[0, E.SPEED]
        x = state[0, E.X] + v0 * t + 0.5 * accel * t**2 + 0.5 * t**3 / 6
        ref = np.stack([x, np.zeros_like(x), np.zeros_like(x)], -1)[None]
        cmd, steer_rate = tracker.control(state, ref)
        applied = model.limit_accel(cmd, np.array([accel]), DT)
        state = model.step(state, applied, steer_rate, DT)
        accel = float(applied[0])
    # the plans' own law from 0.5 m/s for 4 s: 0.5 + 0.25 x 4^2 = 4.5 m/s
    assert state[0, E.SPEED] > 3.5
