"""Known-answer tests of the open-loop metrics (plan ADE/FDE, nuPlan OLS, minADE6 with NMS)."""

from __future__ import annotations

import numpy as np
import pytest

from int2planner.metrics.open_loop import nms_select, open_loop_score, plan_errors, prediction_errors

T = 80
TIME = (np.arange(T) + 1) * 0.1


def _straight(speed: float, y: float = 0.0, heading: float = 0.0) -> np.ndarray:
    p = np.zeros((1, T, 3))
    p[0, :, 0] = speed * TIME
    p[0, :, 1] = y
    p[0, :, 2] = heading
    return p


def _circle(radius: float = 20.0, speed: float = 8.0, heading_offset: float = 0.0) -> np.ndarray:
    w = speed / radius
    a = -np.pi / 2 + w * TIME
    h = np.angle(np.exp(1j * (w * TIME + heading_offset)))
    return np.stack([radius * np.cos(a), radius + radius * np.sin(a), h], -1)[None]


VALID = np.ones((1, T), bool)


@pytest.mark.parametrize("expert", [_straight(10.0), _circle()], ids=["straight", "turning"])
def test_plan_equal_to_expert_scores_one(expert):
    ade, fde = plan_errors(expert, expert, VALID)
    assert ade[0] == 0.0 and fde[0] == 0.0
    assert open_loop_score(expert, expert, VALID)["ols"][0] == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("plan", "expert", "ade", "fde", "ols"),
    [
        # 2 m lateral offset: every error 2 m -> ADE/FDE scores 1 - 2/8, headings perfect
        (_straight(10.0, y=2.0), _straight(10.0), 2.0, 2.0, (0.75 + 0.75 + 2 + 2) / 6),
        # 5 m offset: below the 6/8/16 m miss thresholds
        (_straight(10.0, y=5.0), _straight(10.0), 5.0, 5.0, (0.375 + 0.375 + 2 + 2) / 6),
        # 7 m offset: a miss at the 3 s horizon (7 > 6 m) -> multiplier 0
        (_straight(10.0, y=7.0), _straight(10.0), 7.0, 7.0, 0.0),
        # 0.4 rad heading error on a turn: heading scores 1 - 0.4/0.8 = 0.5
        (_circle(heading_offset=0.4), _circle(), 0.0, 0.0, (1 + 1 + 2 * 0.5 + 2 * 0.5) / 6),
        # 9 vs 10 m/s: 1 Hz errors 1..8 m; ADE per horizon 2, 3, 4.5; FDE 3, 5, 8
        (
            _straight(9.0),
            _straight(10.0),
            0.1 * 40.5,
            8.0,
            ((1 - (2 + 3 + 4.5) / 3 / 8) + (1 - (3 + 5 + 8) / 3 / 8) + 2 + 2) / 6,
        ),
    ],
    ids=["lateral-2m", "lateral-5m", "lateral-7m-miss", "heading-0.4rad", "slower-1mps"],
)
def test_known_errors_and_scores(plan, expert, ade, fde, ols):
    a, f = plan_errors(plan, expert, VALID)
    assert a[0] == pytest.approx(ade, abs=1e-9)
    assert f[0] == pytest.approx(fde, abs=1e-9)
    assert open_loop_score(plan, expert, VALID)["ols"][0] == pytest.approx(ols, abs=1e-9)


def test_shorter_future_uses_the_horizons_it_has():
    plan, expert = _straight(9.0), _straight(10.0)
    valid = np.zeros((1, T), bool)
    valid[0, :50] = True  # 5 s of future: horizons 3 and 5 s only
    ade, fde = plan_errors(plan, expert, valid)
    assert ade[0] == pytest.approx(0.1 * 25.5) and fde[0] == pytest.approx(5.0)
    r = open_loop_score(plan, expert, valid)
    assert r["ade"][0] == pytest.approx((2 + 3) / 2) and r["fde"][0] == pytest.approx((3 + 5) / 2)
    valid[0, 20:] = False  # 2 s: no horizon fits -> no score
    assert np.isnan(open_loop_score(plan, expert, valid)["ols"][0])


def test_vectorised_over_scenarios_matches_one_by_one():
    plans = np.concatenate([_straight(10.0, y=2.0), _straight(9.0), _circle(heading_offset=0.4)])
    experts = np.concatenate([_straight(10.0), _straight(10.0), _circle()])
    valid = np.ones((3, T), bool)
    batch = open_loop_score(plans, experts, valid)["ols"]
    one = [
        open_loop_score(plans[i : i + 1], experts[i : i + 1], valid[i : i + 1])["ols"][0] for i in range(3)
    ]
    np.testing.assert_allclose(batch, one)


def _modes_around(gt: np.ndarray, lateral: list[float]) -> np.ndarray:
    """(1, M, T, 2) copies of gt (T, 2) shifted sideways by ``lateral`` [m]."""
    out = np.repeat(gt[None, None], len(lateral), axis=1).copy()
    out[0, :, :, 1] += np.asarray(lateral)[:, None]
    return out


def test_nms_brings_a_distinct_low_score_mode_into_the_six():
    gt = np.stack([TIME * 10.0, np.zeros(T)], -1)
    # six near-duplicates 5 m off (endpoints within 2.5 m of each other), the exact mode ranked last
    modes = _modes_around(gt, [5.0, 5.2, 5.4, 5.6, 5.8, 6.0, 0.0])
    scores = np.array([[0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.1]])
    sel = nms_select(modes, scores)
    assert 6 in sel[0].tolist()
    ade, fde = prediction_errors(modes, scores, gt[None], np.ones((1, T), bool))
    assert ade[0] == pytest.approx(0.0) and fde[0] == pytest.approx(0.0)


def test_min_over_six_distinct_modes_excludes_the_seventh():
    gt = np.stack([TIME * 10.0, np.zeros(T)], -1)
    modes = _modes_around(gt, [3.0, 6.0, 9.0, 12.0, 15.0, 18.0, 0.0])  # all endpoints > 2.5 m apart
    scores = np.array([[0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.1]])
    ade, fde = prediction_errors(modes, scores, gt[None], np.ones((1, T), bool))
    assert ade[0] == pytest.approx(3.0) and fde[0] == pytest.approx(3.0)


def test_prediction_errors_use_valid_steps_only():
    gt = np.stack([TIME * 10.0, np.zeros(T)], -1)
    modes = _modes_around(gt, [1.0])
    modes[0, 0, 40:, 1] += 100.0  # wrong where the ground truth is invalid
    valid = np.zeros((1, T), bool)
    valid[0, :40] = True
    ade, fde = prediction_errors(modes, np.ones((1, 1)), gt[None], valid)
    assert ade[0] == pytest.approx(1.0) and fde[0] == pytest.approx(1.0)
