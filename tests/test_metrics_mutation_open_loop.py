"""Known-answer tests that kill mutants of the open-loop metrics and of ``evaluate_planner``
(docs/mutation.md)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from int2planner.errors import InputError
from int2planner.metrics.evaluate import (
    PlanFailedError,
    _checked_plan,
    _expert_future,
    _scenario_prediction_errors,
    evaluate_planner,
)
from int2planner.metrics.open_loop import (
    OpenLoopScoreConfig,
    nms_select,
    open_loop_score,
    plan_errors,
    prediction_errors,
)
from int2planner.planners.base import Predictions, Trajectory
from int2planner.planners.simple import ConstantVelocityPlanner
from int2planner.scenario.types import AgentType
from scenes import scenario, straight

T = np.arange(1, 81) * 0.1  # plan / expert times [s]


def _expert(speed: float = 10.0, steps: int = 80) -> np.ndarray:
    """(steps, 3) poses driving east along y = 0."""
    p = np.zeros((steps, 3))
    p[:, 0] = speed * T[:steps]
    return p


# -- OpenLoopScoreConfig ---------------------------------------------------------------------------


def test_score_config_needs_one_miss_threshold_per_horizon():
    with pytest.raises(ValueError, match=r"^OpenLoopScoreConfig: 2 horizons but 3 miss thresholds; give one"):
        OpenLoopScoreConfig(horizons_s=(3, 5))


# -- plan_errors -----------------------------------------------------------------------------------


@pytest.mark.filterwarnings("error")  # no 0 / 0 warning for a scenario without valid steps
def test_plan_errors_per_scenario_valid_steps():
    """Lateral error 0.1 k m at step k. Scenario 0: all 10 steps valid; 1: the first 4; 2: none; 3:
    only the first."""
    expert = np.zeros((4, 10, 3))
    plan = expert.copy()
    plan[:, :, 1] = 0.1 * np.arange(1, 11)
    valid = np.zeros((4, 10), bool)
    valid[0] = True
    valid[1, :4] = True
    valid[3, 0] = True
    ade, fde = plan_errors(plan, expert, valid)
    assert ade[[0, 1, 3]] == pytest.approx([0.55, 0.25, 0.1])
    assert fde[[0, 1, 3]] == pytest.approx([1.0, 0.4, 0.1])
    assert np.isnan(ade[2]) and np.isnan(fde[2])


# -- open_loop_score -------------------------------------------------------------------------------


def _ramp_plan(expert: np.ndarray, lateral_per_s: float, heading_per_s: float) -> np.ndarray:
    plan = expert.copy()
    n = len(expert)
    plan[:, 1] += lateral_per_s * T[:n]
    plan[:, 2] += heading_per_s * T[:n]
    return plan


def test_open_loop_score_all_outputs_known():
    """Displacement 0.1 t m and heading error 0.05 t rad at t = 1..8 s. Per horizon (3, 5, 8 s):
    ADE 0.1 (h + 1) / 2, FDE 0.1 h, AHE 0.05 (h + 1) / 2, FHE 0.05 h; averaged over horizons."""
    expert = _expert()
    plan = _ramp_plan(expert, 0.1, 0.05)
    r = open_loop_score(plan[None], expert[None], np.ones((1, 80), bool))
    h = np.array([3, 5, 8])
    ade, fde = np.mean(0.1 * (h + 1) / 2), np.mean(0.1 * h)
    ahe, fhe = np.mean(0.05 * (h + 1) / 2), np.mean(0.05 * h)
    scores = [1 - ade / 8, 1 - fde / 8, 1 - ahe / 0.8, 1 - fhe / 0.8]
    expected = {
        "ade": ade,
        "fde": fde,
        "ahe": ahe,
        "fhe": fhe,
        "ade_score": scores[0],
        "fde_score": scores[1],
        "ahe_score": scores[2],
        "fhe_score": scores[3],
        "miss_multiplier": 1.0,
        "ols": (scores[0] + scores[1] + 2 * scores[2] + 2 * scores[3]) / 6,
    }
    assert set(r) == set(expected)
    for k, v in expected.items():
        assert r[k][0] == pytest.approx(v), k


def test_open_loop_score_of_a_79_step_future_leaves_out_8_s():
    """7.9 s of plan and future: the 8 s sample (row 79) does not exist, so only the 3 and 5 s
    horizons count: ADE (0.2 + 0.3) / 2."""
    expert = _expert(steps=79)
    plan = _ramp_plan(expert, 0.1, 0.0)
    r = open_loop_score(plan[None], expert[None], np.ones((1, 79), bool))
    assert r["ade"][0] == pytest.approx(0.25) and r["fde"][0] == pytest.approx(0.4)


def test_miss_threshold_is_exclusive_and_per_scenario():
    """A constant 6 m offset is no miss at 3 s (maximum 6 m is not above 6 m); 7 m is."""
    expert = _expert()
    plans = np.stack([expert, expert, expert])
    plans[0, :, 1] += 6.0
    plans[1, :, 1] += 7.0
    r = open_loop_score(plans, np.stack([expert] * 3), np.ones((3, 80), bool))
    assert r["miss_multiplier"].tolist() == [1.0, 0.0, 1.0]
    assert r["ols"] == pytest.approx([(2 * (1 - 6 / 8) + 4) / 6, 0.0, 1.0])


def test_max_miss_rate_zero_still_allows_no_miss():
    expert = _expert()
    r = open_loop_score(
        expert[None], expert[None], np.ones((1, 80), bool), OpenLoopScoreConfig(max_miss_rate=0.0)
    )
    assert r["miss_multiplier"][0] == 1.0 and r["ols"][0] == pytest.approx(1.0)


# -- nms_select / prediction_errors ----------------------------------------------------------------


def _modes(ends: list[tuple[float, float]], t: int = 3) -> np.ndarray:
    """(M, t, 2) modes along x that share every point but the last, which is ``ends[m]``."""
    out = np.zeros((len(ends), t, 2))
    out[:, :, 0] = np.arange(1, t + 1)
    out[:, -1] = ends
    return out


def test_nms_uses_endpoints_and_an_inclusive_distance():
    """Three modes by descending score; with k = 2 the second survives only when its endpoint is
    more than 2.5 m from the first's. Agent 0: 2.5 m apart (suppressed, the far third is picked);
    agent 1: 2.6 m (kept)."""
    scores = np.array([[0.5, 0.4, 0.1], [0.5, 0.4, 0.1]])
    trajs = np.stack([_modes([(3, 0), (3, 2.5), (3, 20)]), _modes([(3, 0), (3, 2.6), (3, 20)])])
    assert nms_select(trajs, scores, k=2).tolist() == [[0, 2], [0, 1]]


def test_prediction_errors_known():
    """Ground truth along x at 1 m per step, 7 steps (cut to the modes' 5). Mode 0: lateral error
    0.1 k at step k; mode 1: 0.35 m. Agents: 0 all valid (minADE 0.3 from mode 0, minFDE 0.35 from
    mode 1); 1 the first 3 steps (0.2, 0.3); 2 none (NaN); 3 only the first (0.1, 0.1)."""
    gt = np.zeros((4, 7, 2))
    gt[:, :, 0] = np.arange(1, 8)
    modes = np.zeros((4, 2, 5, 2))
    modes[:, :, :, 0] = np.arange(1, 6)
    modes[:, 0, :, 1] = 0.1 * np.arange(1, 6)
    modes[:, 1, :, 1] = 0.35
    scores = np.tile([0.4, 0.6], (4, 1))
    valid = np.zeros((4, 7), bool)
    valid[0] = True
    valid[1, :3] = True
    valid[3, 0] = True
    with np.errstate(all="raise"):
        ade, fde = prediction_errors(modes, scores, gt, valid)
    assert ade.dtype == float and fde.dtype == float
    assert ade[[0, 1, 3]] == pytest.approx([0.3, 0.2, 0.1]) and fde[[0, 1, 3]] == pytest.approx(
        [0.35, 0.3, 0.1]
    )
    assert np.isnan(ade[2]) and np.isnan(fde[2])
    # k = 1: the top-scored mode (1) only
    ade1, fde1 = prediction_errors(modes, scores, gt, valid, k=1)
    assert ade1[0] == pytest.approx(0.35) and fde1[0] == pytest.approx(0.35)


@pytest.mark.filterwarnings("error")
def test_prediction_errors_without_valid_steps_warn_nothing():
    modes = np.zeros((1, 2, 4, 2))
    ade, fde = prediction_errors(modes, np.ones((1, 2)), np.zeros((1, 4, 2)), np.zeros((1, 4), bool))
    assert np.isnan(ade[0]) and np.isnan(fde[0])


# -- evaluate: plans, expert futures, predictions --------------------------------------------------


def test_checked_plan_failures_and_their_messages():
    with pytest.raises(PlanFailedError, match=r"^planner returned str, not a Trajectory$"):
        _checked_plan("plan", 80)
    bad = Trajectory(np.zeros((80, 3)))
    object.__setattr__(bad, "poses", np.full((80, 3), np.nan))
    with pytest.raises(PlanFailedError, match=r"^trajectory\.poses: non-finite values$"):
        _checked_plan(bad, 80)
    msg = "plan has 10 steps (1.0 s), the evaluated horizon is 80 steps (8.0 s)"
    with pytest.raises(PlanFailedError, match=f"^{re.escape(msg)}$"):
        _checked_plan(Trajectory(np.zeros((10, 3))), 80)


def test_checked_plan_cuts_long_plans_and_pads_short_ones():
    poses = np.arange(300, dtype=float).reshape(100, 3)
    assert _checked_plan(Trajectory(poses), 80).tolist() == poses[:80].tolist()
    short = _checked_plan(Trajectory(poses[:50]), 50)
    assert short[:50].tolist() == poses[:50].tolist() and not short[50:].any()


def test_expert_future_is_the_80_steps_after_the_present():
    """The hand scenes' present is step 20; a 121-step log has 100 future steps, of which 80 count."""
    sc = scenario(straight(5.0, 0.0, 8.0, steps=121))
    poses, valid = _expert_future(sc, 80)
    assert poses.shape == (80, 3) and valid.all()
    assert poses[:, 0] == pytest.approx(sc.ego_states[21:101, 0])
    short = scenario(straight(5.0, 0.0, 8.0, steps=61))
    poses, valid = _expert_future(short, 80)
    assert valid.tolist() == [True] * 40 + [False] * 40 and not poses[40:].any()


class _Predictor(ConstantVelocityPlanner):
    """Constant velocity, plus fixed predictions."""

    def __init__(self, preds, steps: int = 80):
        super().__init__(steps)
        self.preds = preds

    def last_predictions(self):
        return self.preds


def _predicted_scene():
    """Ego, a0 (6 m/s at y = 3.5) and a1 (4 m/s, invalid for its last 10 of 60 predicted steps);
    predictions for the ego (ignored), a1, an unknown id (ignored) and a0. a0: mode 0 exact (min 0);
    a1: mode 0 1 m to the side (ADE = FDE = 1), mode 1 0.02 k m at step k (over the 50 valid
    steps ADE 0.51, FDE 1.0): minADE 0.51, minFDE 1.0. Means over a0, a1: 0.255, 0.5."""
    sc = scenario(
        straight(5.0, 0.0, 8.0),
        others=[
            (straight(20.0, 3.5, 6.0), AgentType.CAR, 4.5, 1.9),
            (straight(40.0, 0.0, 4.0), AgentType.CAR, 4.5, 1.9),
        ],
    )
    sc.agents.valid[2, 21 + 50 :] = False
    fut = sc.agents.xy[:, 21:81]  # (3, 60, 2)
    k = np.arange(1, 61)
    traj = np.zeros((4, 2, 60, 2))
    traj[0] = fut[0]  # the ego
    traj[1, 0] = fut[2] + [0.0, 1.0]
    traj[1, 1] = fut[2] + np.stack([np.zeros(60), 0.02 * k], -1)
    traj[2] = fut[1] + 50.0  # an id the scenario does not have
    traj[3, 0] = fut[1]
    traj[3, 1] = fut[1] + [0.0, 5.0]
    preds = Predictions(np.array(["ego", "a1", "ghost", "a0"]), traj, np.tile([0.6, 0.4], (4, 1)))
    return sc, preds


def test_scenario_prediction_errors_known():
    sc, preds = _predicted_scene()
    assert _scenario_prediction_errors(_Predictor(preds), sc) == pytest.approx((0.255, 0.5))
    assert _scenario_prediction_errors(_Predictor(None), sc) is None
    only_ego = Predictions(preds.agent_ids[:1], preds.trajectories[:1], preds.scores[:1])
    assert np.isnan(_scenario_prediction_errors(_Predictor(only_ego), sc)).all()
    sc.agents.valid[1:, 21:] = False  # no predicted agent has a valid future
    assert np.isnan(_scenario_prediction_errors(_Predictor(preds), sc)).all()


def test_evaluate_planner_reports_prediction_errors():
    sc, preds = _predicted_scene()
    r = evaluate_planner([sc], _Predictor(preds), "pred", progress=False)
    assert r["pred_minade6"] == pytest.approx(0.255) and r["pred_minfde6"] == pytest.approx(0.5)
    assert r["by_type"] == {} and r["scored"] == 1


def _hand(k: int):
    s = scenario(straight(5.0 + k, 0.0, 8.0))
    return s.__class__(**{**s.__dict__, "scenario_id": f"s{k}", "types": ("high_magnitude_speed",)})


def test_evaluate_planner_needs_scenarios():
    with pytest.raises(InputError, match=r"^--data: no scenarios to evaluate \(empty dataset or split\)$"):
        evaluate_planner([], ConstantVelocityPlanner(), "cv", progress=False)


@pytest.mark.parametrize("steps", [2, 79])
def test_a_plan_shorter_than_the_future_fails(steps):
    r = evaluate_planner([_hand(0)], ConstantVelocityPlanner(steps), "cv", progress=False)
    assert r["scored"] == 0 and r["ols"] == 0.0 and r["miss_rate"] == 1.0
    (f,) = r["failed"]
    assert f["error"].startswith(f"plan has {steps} steps") and "horizon is 80 steps" in f["error"]


def test_an_empty_plan_is_fine_without_a_valid_future():
    sc = _hand(0)
    sc.agents.valid[sc.ego_index, sc.current_index + 1 :] = False
    r = evaluate_planner([sc], ConstantVelocityPlanner(0), "cv", progress=False)
    assert r["failed"] == [] and r["scored"] == 1 and r["ols"] is None and r["plan_ade"] is None


class _Offset(ConstantVelocityPlanner):
    """Constant velocity shifted ``dy`` m to the left."""

    def __init__(self, dy: float):
        super().__init__()
        self.dy = dy

    def compute_trajectory(self, planner_input):
        p = super().compute_trajectory(planner_input).poses.copy()
        p[:, 1] += self.dy
        return Trajectory(p)


def test_fde_of_exactly_2_m_is_no_miss_and_the_score_config_is_used():
    """The hand scenes drive at constant velocity: a plan 2 m to the side has ADE = FDE = 2 m at
    every horizon and no heading error: OLS (2 (1 - 2 / 8) + 4) / 6, or with an 4 m error
    threshold (2 (1 - 2 / 4) + 4) / 6."""
    scen = [_hand(0), _hand(1)]
    r = evaluate_planner(scen, _Offset(2.0), "off", progress=False)
    assert r["plan_ade"] == pytest.approx(2.0) and r["plan_fde"] == pytest.approx(2.0)
    assert r["miss_rate"] == 0.0
    assert r["ols"] == pytest.approx((2 * 0.75 + 4) / 6)
    cfg = OpenLoopScoreConfig(max_l2_error_m=4.0)
    assert evaluate_planner(scen, _Offset(2.0), "off", progress=False, score_config=cfg)[
        "ols"
    ] == pytest.approx((2 * 0.5 + 4) / 6)
    assert evaluate_planner(scen, _Offset(2.5), "off", progress=False)["miss_rate"] == 1.0


def test_evaluate_planner_shows_progress_by_default(capsys):
    scen = (s for s in [_hand(0), _hand(1)])  # a generator: the total comes from ``total``
    evaluate_planner(scen, ConstantVelocityPlanner(), "cv", total=2)
    err = capsys.readouterr().err
    assert "evaluate cv" in err and "2/2" in err
    assert re.search(r"(\dscn/s|s/scn)\]", err), err
