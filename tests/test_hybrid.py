"""Int2Planner*'s post-processing on hand-made scenes with known answers (tests/scenes.py).

The learned part is replaced by :class:`ScriptedModel`, which returns the plans and predictions a
test gives it (global frame), so each rule is tested on its own; the real network runs in
``test_hybrid_with_the_bundled_model_drives_a_sumo_scenario``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from int2planner.cli import main
from int2planner.geometry import box_corners, boxes_overlap
from int2planner.planners.base import PlannerInitialization, Predictions, planner_input_from_scenario
from int2planner.planners.int2planner import Int2PlannerOutputs
from int2planner.planners.int2planner_hybrid import (
    HybridConfig,
    Int2PlannerHybrid,
    fit_profile,
    profile_matrix,
)
from int2planner.planners.registry import make_planner
from int2planner.scenario.types import AgentType, TrafficLightState
from scenes import scenario, straight

T = 80
EGO_L = CAR_L = 4.5


class ScriptedModel:
    """Stands in for :class:`Int2Planner`: ``plans`` (M, T, 2) with ``scores`` (M,), and
    ``predictions`` (A, P, T, 2) with ``pred_scores`` (A, P) for history rows ``agents`` (A,)."""

    def __init__(self, plans, scores=None, predictions=None, pred_scores=None, agents=()):
        self.plans = np.asarray(plans, float)
        self.scores = (
            np.full(len(self.plans), 1.0 / len(self.plans)) if scores is None else np.asarray(scores)
        )
        self.predictions = None if predictions is None else np.asarray(predictions, float)
        self.pred_scores = None if pred_scores is None else np.asarray(pred_scores, float)
        self.agents = np.asarray(agents, np.int64)

    def initialize(self, initialization: PlannerInitialization) -> None:
        pass

    def infer(self, planner_input) -> Int2PlannerOutputs:
        return Int2PlannerOutputs(
            plans=self.plans,
            plan_scores=self.scores,
            best=int(np.argmax(self.scores)),
            ego_intention=np.zeros((len(self.plans), 2)),
            ego_intention_valid=np.ones(len(self.plans), bool),
            predictions=self.predictions,
            prediction_scores=self.pred_scores,
            prediction_agents=self.agents,
            features=None,  # type: ignore[arg-type]
        )

    def last_predictions(self) -> Predictions | None:
        return None


def _line_plan(x0: float, speed: float, y: float | np.ndarray = 0.0) -> np.ndarray:
    """(1, T, 2) a plan east along y from x0 at ``speed``."""
    t = (np.arange(T) + 1) * 0.1
    return np.stack([x0 + speed * t, np.broadcast_to(y, (T,))], axis=1)[None]


def _run(sc, model: ScriptedModel, config: HybridConfig | None = None):
    p = Int2PlannerHybrid(model, config)  # type: ignore[arg-type]
    p.initialize(PlannerInitialization(map=sc.map, route=sc.route))
    return p, p.compute_trajectory(planner_input_from_scenario(sc))


def _stopped(x: float, y: float = 0.0):
    return (straight(x, y, 0.0), AgentType.CAR, CAR_L, 1.9)


def test_fit_profile_equals_scipys_bounded_least_squares():
    rng = np.random.default_rng(0)
    a_acc, k_acc = profile_matrix(T, 0.1, 2)
    a_jerk, k_jerk = profile_matrix(T, 0.1, 3)
    for _ in range(30):
        target = np.cumsum(rng.uniform(0.0, 1.5, T))
        ub = np.full(T, np.inf)
        k = int(rng.integers(5, 70))
        ub[k:] = target[k] - rng.uniform(0.0, 10.0)
        ub = np.maximum(np.minimum.accumulate(ub[::-1])[::-1], 0.0)
        x = fit_profile(target, 0.0, 8.0, 0.5, 1.0, 0.3, 0.0, ub)
        known = np.array([-1.6 + 0.01, -0.8 + 0.0025, 0.0])  # the past at 8 m/s, 0.5 m/s^2
        a = np.concatenate([np.eye(T), a_acc, np.sqrt(0.3) * a_jerk])
        b = np.concatenate([target, -(k_acc @ known), -np.sqrt(0.3) * (k_jerk @ known)])
        ref = lsq_linear(a, b, bounds=(np.zeros(T), np.maximum(ub, 1e-12)), method="bvls", tol=1e-12).x
        np.testing.assert_allclose(x, ref, atol=1e-6)


def test_fit_profile_without_penalties_is_the_target_and_keeps_a_constant_speed():
    target = 3.0 + 10.0 * (np.arange(T) + 1) * 0.1
    np.testing.assert_allclose(fit_profile(target, 3.0, 10.0, 0.0, 0.0, 0.0), target, atol=1e-9)
    # a target that is the present motion continued costs no acceleration or jerk: kept exactly
    np.testing.assert_allclose(fit_profile(target, 3.0, 10.0, 0.0, 5.0, 5.0), target, atol=1e-9)


def test_free_road_returns_the_learned_plan_smoothed():
    sc = scenario(straight(0.0, 0.0, 8.0))  # ego at x = 16 m, 8 m/s
    rng = np.random.default_rng(1)
    plan = _line_plan(16.0, 8.0, y=rng.normal(0.0, 0.05, T))
    p, traj = _run(sc, ScriptedModel(plan))
    np.testing.assert_allclose(traj.xy[:, 0], plan[0, :, 0], atol=0.1)
    assert np.abs(traj.xy[:, 1]).max() < 0.05  # the jitter does not survive
    assert np.abs(traj.heading).max() < 0.02
    c = p.last_candidates[p.last_choice]
    assert c.collision_free and c.inside and not c.capped.any()


def test_lateral_displacement_is_held_to_the_reference_line():
    sc = scenario(straight(0.0, 0.0, 8.0))
    drift = np.linspace(0.0, -3.0, T)  # the plan drifts off the right edge of lane A_0 (y = -1.75)
    p, traj = _run(sc, ScriptedModel(_line_plan(16.0, 8.0, y=drift)))
    assert np.abs(traj.xy[:, 1]).max() <= 0.5 + 1e-6
    assert traj.xy[-1, 1] < -0.4  # towards the plan's side, as far as allowed
    assert p.last_candidates[p.last_choice].inside


def test_stops_behind_a_car_the_model_predicts_stopped():
    lead_x = 50.0
    sc = scenario(straight(0.0, 0.0, 8.0), others=[_stopped(lead_x)])
    pred = np.zeros((1, 1, T, 2))
    pred[..., 0] = lead_x
    model = ScriptedModel(_line_plan(16.0, 8.0), predictions=pred, pred_scores=[[1.0]], agents=[1])
    p, traj = _run(sc, model)
    contact = lead_x - CAR_L / 2 - EGO_L / 2  # ego centre where its front touches the lead
    # aims 2 m short (gap_m, a soft target), never closer than 0.5 m (hard_gap_m, a bound)
    assert contact - 2.0 - 1.0 < traj.xy[-1, 0] < contact - 2.0 + 1.0
    assert traj.xy[:, 0].max() <= contact - 0.5 + 1e-6
    lead = box_corners(np.array([lead_x, 0.0]), np.array(0.0), CAR_L, 1.9)
    ego = box_corners(traj.xy, traj.heading, EGO_L, 1.9)
    assert not boxes_overlap(ego, lead[None]).any()
    assert np.all(np.diff(traj.xy[:, 0]) >= -1e-9)  # never backwards
    assert p.last_candidates[p.last_choice].capped[-1]


def test_the_check_is_against_the_models_predictions_not_the_log():
    # logged: the car ahead stands; predicted: it drives away at 12 m/s. Int2Planner* trusts the
    # model (the paper's "integrated prediction trajectories"), so it does not brake for it.
    sc = scenario(straight(0.0, 0.0, 8.0), others=[_stopped(50.0)])
    pred = np.zeros((1, 1, T, 2))
    pred[..., 0] = 50.0 + 12.0 * (np.arange(T) + 1) * 0.1
    model = ScriptedModel(_line_plan(16.0, 8.0), predictions=pred, pred_scores=[[1.0]], agents=[1])
    _, traj = _run(sc, model)
    np.testing.assert_allclose(traj.xy[-1, 0], 16.0 + 64.0, atol=0.5)


def test_unlikely_predicted_modes_are_not_obstacles():
    sc = scenario(straight(0.0, 0.0, 8.0), others=[_stopped(44.0, y=3.5)])  # in the next lane
    pred = np.zeros((1, 2, T, 2))
    pred[:, 0, :, 0], pred[:, 0, :, 1] = 44.0, 3.5  # likely: stays where it is
    # unlikely (0.05): cuts in within 1 s, from (44, 3.5) to (50, 0), and stops there (at -30 deg)
    u = np.minimum((np.arange(T) + 1) / 10.0, 1.0)
    pred[:, 1, :, 0], pred[:, 1, :, 1] = 44.0 + 6.0 * u, 3.5 * (1.0 - u)
    model = ScriptedModel(_line_plan(16.0, 8.0), predictions=pred, pred_scores=[[0.95, 0.05]], agents=[1])
    _, traj = _run(sc, model)
    assert traj.xy[-1, 0] > 75.0
    # the same mode at 0.5 counts: the ego aims 2 m short of the cut-in car's box (rotated 30 deg, so it
    # reaches 4.5 / 2 cos 30 + 1.9 / 2 sin 30 = 2.42 m back from its centre along the lane)
    model.pred_scores = np.array([[0.5, 0.5]])
    _, traj = _run(sc, model)
    reach = CAR_L / 2 * np.cos(np.pi / 6) + 1.9 / 2 * np.sin(np.pi / 6)
    stop = 50.0 - reach - EGO_L / 2 - 2.0
    assert stop - 1.0 < traj.xy[-1, 0] < stop + 1.0 and traj.xy[:, 0].max() <= stop + 1.5 + 0.05


def test_agents_the_model_did_not_predict_move_at_constant_velocity():
    # no predictions at all: the stopped car ahead is an obstacle at its present position
    sc = scenario(straight(0.0, 0.0, 8.0), others=[_stopped(50.0)])
    _, traj = _run(sc, ScriptedModel(_line_plan(16.0, 8.0)))
    contact = 50.0 - CAR_L / 2 - EGO_L / 2
    assert contact - 3.0 < traj.xy[-1, 0] < contact - 1.0 and traj.xy[:, 0].max() <= contact - 0.5 + 1e-6


@pytest.mark.parametrize(
    ("light", "stops"), [(TrafficLightState.RED, True), (TrafficLightState.GREEN, False)]
)
def test_red_light_stop_line_bounds_the_plan(light, stops):
    sc = scenario(straight(44.0, 0.0, 8.0), lights={":J_0": int(light)})  # ego at x = 60 m now
    _, traj = _run(sc, ScriptedModel(_line_plan(60.0, 8.0)))
    stop_line = 100.0  # start of the connector :J_0
    if stops:
        assert stop_line - EGO_L / 2 - 3.0 < traj.xy[-1, 0] <= stop_line - EGO_L / 2 + 1e-6
    else:
        assert traj.xy[-1, 0] > stop_line + 10.0


def test_the_most_confident_clean_candidate_wins():
    lead_x = 50.0
    sc = scenario(straight(0.0, 0.0, 8.0), others=[_stopped(lead_x)])
    pred = np.zeros((1, 1, T, 2))
    pred[..., 0] = lead_x
    plans = np.concatenate([_line_plan(16.0, 8.0), _line_plan(16.0, 3.0)])  # fast (0.7), slow (0.3)
    model = ScriptedModel(plans, scores=[0.7, 0.3], predictions=pred, pred_scores=[[1.0]], agents=[1])
    p, _ = _run(sc, model, HybridConfig(candidates=2, selection="confidence"))
    # by confidence; the first made safe is taken and the slower one is not even post-processed
    assert [c.mode for c in p.last_candidates] == [0]
    assert p.last_choice == 0 and p.last_candidates[0].collision_free


@pytest.mark.parametrize(("selection", "chosen"), [("confidence", 0), ("progress", 1)])
def test_the_selection_rule_picks_among_the_plausible_clean_candidates(selection, chosen):
    # free road at 8 m/s; the model's modes: 6 m/s (0.5), 8 m/s (0.3), 12 m/s (0.2, less than half as
    # likely as the best: not plausible). By confidence the slow mode; by progress the 8 m/s one,
    # never the implausible 12 m/s
    sc = scenario(straight(0.0, 0.0, 8.0))
    plans = np.concatenate([_line_plan(16.0, v) for v in (6.0, 8.0, 12.0)])
    model = ScriptedModel(plans, scores=[0.5, 0.3, 0.2])
    p, traj = _run(sc, model, HybridConfig(candidates=6, selection=selection, plausible_ratio=0.5))
    assert p.last_candidates[p.last_choice].mode == chosen
    np.testing.assert_allclose(traj.xy[-1, 0] - 16.0, (6.0, 8.0)[chosen] * 8.0, atol=3.0)
    made = sorted(c.mode for c in p.last_candidates)
    # the 12 m/s mode is never made; by progress the 8 m/s one is made first, and as it is clean,
    # the 6 m/s one (which cannot get further) is not made at all
    assert made == {"confidence": [0], "progress": [1]}[selection]


def test_by_progress_a_faster_mode_does_not_win_past_an_obstacle():
    # a car the model predicts stopped 50 m ahead bounds every mode alike: the progress rule gains
    # nothing by choosing the fast mode, and the result stops short of the car as before
    lead_x = 50.0
    sc = scenario(straight(0.0, 0.0, 8.0), others=[_stopped(lead_x)])
    pred = np.zeros((1, 1, T, 2))
    pred[..., 0] = lead_x
    plans = np.concatenate([_line_plan(16.0, 8.0), _line_plan(16.0, 14.0)])
    model = ScriptedModel(plans, scores=[0.6, 0.4], predictions=pred, pred_scores=[[1.0]], agents=[1])
    p, traj = _run(sc, model, HybridConfig(candidates=6, selection="progress"))
    assert traj.xy[:, 0].max() <= lead_x - CAR_L / 2 - EGO_L / 2 - 0.5 + 1e-6
    assert all(c.collision_free for c in p.last_candidates)


def test_registry_builds_the_hybrid_on_the_bundled_checkpoint():
    p = make_planner("int2planner_hybrid")
    assert isinstance(p, Int2PlannerHybrid) and p.name == "int2planner_hybrid"
    assert p.model.name == "int2planner"


@pytest.mark.sumo
def test_hybrid_with_the_bundled_model_drives_a_sumo_scenario(tiny_cl_ds, tmp_path):
    ds = tiny_cl_ds
    out = tmp_path / "h.json"
    sim = ["simulate", "--data", str(ds), "--planner", "int2planner_hybrid", "--mode", "nonreactive"]
    assert (
        main(
            [*sim, "--out", str(out), "--max-steps", "40", "--step-budget-s", "10", "--limit", "1", "--quiet"]
        )
        == 0
    )
    r = json.loads(out.read_text())
    assert r["failed"] == [] and r["per_scenario"][0]["steps"] == 40
    assert r["metrics"]["no_ego_at_fault_collisions"] == 1.0


def test_a_standing_egos_wait_then_go_plan_drives_off_now():
    # the logged drivers' start-up delay, learned: stand for 1.5 s, then accelerate at 1.5 m/s^2
    sc = scenario(straight(16.0, 0.0, 0.0))  # standing at x = 16 m
    t = (np.arange(T) + 1) * 0.1
    go = np.maximum(t - 1.5, 0.0)
    plan = np.stack([16.0 + 0.75 * go**2, np.zeros(T)], axis=1)[None]
    _, traj = _run(sc, ScriptedModel(plan))
    assert traj.xy[9, 0] - 16.0 > 0.3  # moving within the first second (the plan: 0 m)
    # shifted by 1.8 s (the plan has moved 0.1 m at 1.9 s = step 18): at step 61 (6.2 s) it is about
    # where the plan is at its last step (8.0 s), 0.75 x 6.5^2 = 31.7 m
    assert abs((traj.xy[61, 0] - 16.0) - 0.75 * 6.5**2) < 1.0
    off = HybridConfig(remove_start_delay=False)
    _, kept = _run(sc, ScriptedModel(plan), off)
    assert kept.xy[9, 0] - 16.0 < 0.1


@pytest.mark.parametrize(("p_cross", "yields"), [(0.22, False), (0.5, True)])
def test_a_crossing_agent_counts_by_the_likelihood_of_its_colliding_modes(p_cross, yields):
    # a car standing at (50, -10), heading north across the ego's lane. Likely mode: it stays;
    # the other: it drives into the ego's lane within 2 s and stops there (at x = 50, y = 0)
    crosser = straight(50.0, -10.0, 0.0)
    crosser[:, 2] = np.pi / 2  # heading north
    sc = scenario(straight(0.0, 0.0, 8.0), others=[(crosser, AgentType.CAR, CAR_L, 1.9)])
    pred = np.zeros((1, 2, T, 2))
    pred[..., 0] = 50.0
    pred[:, 0, :, 1] = -10.0
    pred[:, 1, :, 1] = -10.0 + 10.0 * np.minimum((np.arange(T) + 1) / 20.0, 1.0)
    model = ScriptedModel(
        _line_plan(16.0, 8.0), predictions=pred, pred_scores=[[1.0 - p_cross, p_cross]], agents=[1]
    )
    p, traj = _run(sc, model)
    side = 50.0 - 1.9 / 2 - EGO_L / 2  # ego centre where its front touches the crosser's side
    if yields:
        assert traj.xy[:, 0].max() < side and p.last_candidates[p.last_choice].collision_free
    else:  # 0.22 < collision_mass (0.3): the learned plan is kept
        np.testing.assert_allclose(traj.xy[-1, 0], 16.0 + 64.0, atol=0.5)


def test_a_follower_predicted_to_drive_through_the_ego_does_not_hold_it_back():
    # the ego stands at x = 16 m and its plan drives off at 1.5 m/s^2; the car 8 m behind is
    # predicted to drive on at 8 m/s, through the ego (predictions do not know the ego is there).
    # It is behind in the ego's lane now, so it is the follower's to yield: no bound, the plan
    # goes (before, the follower's predicted boxes ahead of the ego held it at x = 16 m)
    sc = scenario(straight(16.0, 0.0, 0.0), others=[_stopped(8.0)])
    t = (np.arange(T) + 1) * 0.1
    plan = np.stack([16.0 + 0.75 * t**2, np.zeros(T)], axis=1)[None]
    pred = np.zeros((1, 1, T, 2))
    pred[..., 0] = 8.0 + 8.0 * t
    model = ScriptedModel(plan, predictions=pred, pred_scores=[[1.0]], agents=[1])
    keep = HybridConfig(remove_start_delay=False)  # the plan as it is, to compare with
    p, traj = _run(sc, model, keep)
    _, alone = _run(scenario(straight(16.0, 0.0, 0.0)), ScriptedModel(plan), keep)  # no other car
    np.testing.assert_allclose(traj.xy, alone.xy, atol=1e-9)
    assert abs(traj.xy[-1, 0] - plan[0, -1, 0]) < 2.0
    assert not p.last_candidates[p.last_choice].capped.any()
    # the same car 8 m ahead, predicted to drive on more slowly than the plan: it bounds the ego
    sc = scenario(straight(16.0, 0.0, 0.0), others=[_stopped(24.0)])
    pred[..., 0] = 24.0 + 3.0 * t
    model = ScriptedModel(plan, predictions=pred, pred_scores=[[1.0]], agents=[1])
    p, traj = _run(sc, model, keep)
    assert traj.xy[-1, 0] <= pred[0, 0, -1, 0] - CAR_L / 2 - EGO_L / 2 - 0.5 + 1e-6
    assert p.last_candidates[p.last_choice].capped.any()
