"""Baseline planners on hand-made scenes with known answers (tests/scenes.py)."""

from __future__ import annotations

import numpy as np
import pytest

from int2planner.errors import InputError
from int2planner.geometry import box_corners, boxes_overlap
from int2planner.metrics.evaluate import evaluate_planner
from int2planner.planners.base import (
    PlannerInitialization,
    initialization_for,
    planner_initialization_from_scenario,
    planner_input_from_scenario,
)
from int2planner.planners.common import Path, idm_rollout
from int2planner.planners.idm import IDMPlanner
from int2planner.planners.pdm_closed import PDMClosedPlanner
from int2planner.planners.registry import PLANNERS, make_planner
from int2planner.planners.simple import ConstantVelocityPlanner, LogReplayPlanner
from int2planner.scenario.types import AgentState, AgentType, TrafficLightState
from scenes import scenario, straight

EGO_L = 4.5
CAR_L = 4.5


def _plan(planner, sc):
    planner.initialize(initialization_for(planner, sc))
    return planner.compute_trajectory(planner_input_from_scenario(sc))


def _stopped(x: float, y: float = 0.0):
    return (straight(x, y, 0.0), AgentType.CAR, CAR_L, 1.9)


def test_constant_velocity_extrapolates_exactly():
    ego = straight(0.0, 0.0, 10.0)
    ego[:, AgentState.VY] = 1.0  # a diagonal velocity vector
    ego[:, AgentState.HEADING] = 0.3
    sc = scenario(ego)
    traj = _plan(ConstantVelocityPlanner(), sc)
    t = (np.arange(80) + 1) * 0.1
    np.testing.assert_allclose(traj.xy[:, 0], ego[20, AgentState.X] + 10.0 * t, atol=1e-9)
    np.testing.assert_allclose(traj.xy[:, 1], 1.0 * t, atol=1e-9)
    np.testing.assert_allclose(traj.heading, 0.3)


def test_log_replay_scores_one_and_needs_the_oracle():
    sc = scenario(straight(0.0, 0.0, 8.0, accel=0.5))
    res = evaluate_planner([sc], LogReplayPlanner(), "log_replay", progress=False)
    assert res["plan_ade"] == 0.0 and res["plan_fde"] == 0.0
    assert res["ols"] == pytest.approx(1.0) and res["miss_rate"] == 0.0
    assert res["pred_minade6"] is None
    with pytest.raises(TypeError, match="OracleInitialization"):
        LogReplayPlanner().initialize(planner_initialization_from_scenario(sc))
    # other planners never see the log
    assert type(initialization_for(IDMPlanner(), sc)) is PlannerInitialization


def test_idm_rollout_free_road_and_stop_behind_obstacle():
    s, v = idm_rollout(
        np.zeros(2), np.full(2, 10.0), np.full(2, 10.0), np.array([[np.inf], [50.0]]), np.zeros((2, 1)), 300
    )
    np.testing.assert_allclose(s[0], 10.0 * (np.arange(300) + 1) * 0.1)  # at the desired speed
    assert v[1, -1] < 0.05 and 48.0 < s[1, -1] <= 50.0 - 0.9  # stopped about min_gap (1 m) short


def test_idm_stops_behind_a_stopped_lead():
    sc = scenario(straight(0.0, 0.0, 8.0), others=[_stopped(50.0)])  # ego at x = 16 m now
    traj = _plan(IDMPlanner(), sc)
    contact = 50.0 - CAR_L / 2 - EGO_L / 2  # ego centre where its front touches the lead
    assert contact - 3.0 < traj.xy[-1, 0] < contact
    assert np.abs(traj.xy[:, 1]).max() < 1e-9
    assert np.linalg.norm(traj.xy[-1] - traj.xy[-2]) / 0.1 < 0.5  # (IDM creeps up to its min gap)


def test_idm_ignores_a_car_in_the_next_lane():
    sc = scenario(straight(0.0, 0.0, 8.0), others=[_stopped(50.0, y=3.5)])
    assert _plan(IDMPlanner(), sc).xy[-1, 0] > 60.0


@pytest.mark.parametrize(
    ("light", "stops"),
    [(TrafficLightState.RED, True), (TrafficLightState.GREEN, False)],
    ids=["red", "green"],
)
def test_idm_red_light(light, stops):
    sc = scenario(straight(44.0, 0.0, 8.0), lights={":J_0": int(light)})  # ego at x = 60 m now
    traj = _plan(IDMPlanner(), sc)
    stop_line = 100.0  # start of the connector :J_0
    if stops:
        assert stop_line - EGO_L / 2 - 4.0 < traj.xy[-1, 0] <= stop_line - EGO_L / 2
        assert np.linalg.norm(traj.xy[-1] - traj.xy[-2]) / 0.1 < 0.5
    else:
        assert traj.xy[-1, 0] > stop_line + 10.0


def test_path_interpolate_and_project_roundtrip():
    p = Path.from_points(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]))
    assert p.length == pytest.approx(20.0)
    pose = p.interpolate(np.array([5.0, 15.0, 25.0]))
    np.testing.assert_allclose(pose[:, :2], [[5, 0], [10, 5], [10, 15]], atol=1e-9)
    s, lat = p.project(np.array([[5.0, 1.0], [11.0, 5.0]]))
    np.testing.assert_allclose(s, [5.0, 15.0])
    np.testing.assert_allclose(lat, [1.0, -1.0])


def test_boxes_overlap_known_cases():
    a = np.array([0.0, 0.0, 0.0, 2.0, 1.0])
    cases = [
        ([3.9, 0.0, 0.0, 2.0, 1.0], True),
        ([4.1, 0.0, 0.0, 2.0, 1.0], False),
        ([0.0, 2.5, np.pi / 2, 2.0, 1.0], True),
        ([3.3, 3.3, np.pi / 4, 2.0, 1.0], False),
    ]
    b = np.array([c for c, _ in cases])
    corners = box_corners(b[:, :2], b[:, 2], 2 * b[:, 3], 2 * b[:, 4])
    got = boxes_overlap(box_corners(a[:2], a[2], 2 * a[3], 2 * a[4])[None], corners)
    assert got.tolist() == [want for _, want in cases]


def test_pdm_picks_the_centreline_on_an_empty_road():
    sc = scenario(straight(0.0, 0.0, 10.0))
    pdm = PDMClosedPlanner()
    traj = _plan(pdm, sc)
    n_spd = len(pdm.config.speed_fractions)
    assert pdm.config.lateral_offsets_m[pdm.last_best // n_spd] == 0.0
    assert pdm.config.speed_fractions[pdm.last_best % n_spd] == 1.0
    assert not pdm.last_emergency
    assert np.abs(traj.xy[:, 1]).max() < 0.05
    assert traj.xy[-1, 0] > 20.0 + 8 * 10.0  # keeps going at about the limit (13.9 m/s)


def test_pdm_stops_behind_a_stopped_vehicle_without_collision():
    sc = scenario(straight(0.0, 0.0, 8.0), others=[_stopped(50.0)])
    pdm = PDMClosedPlanner()
    traj = _plan(pdm, sc)
    lead = box_corners(np.array([50.0, 0.0]), np.array(0.0), CAR_L, 1.9)
    ego = box_corners(traj.xy, traj.heading, EGO_L, 1.9)
    assert not boxes_overlap(ego, lead[None]).any()
    assert traj.xy[-1, 0] < 50.0 - CAR_L / 2 - EGO_L / 2
    assert np.linalg.norm(traj.xy[-1] - traj.xy[-2]) < 0.05


def test_pdm_emergency_brake_when_a_collision_is_imminent():
    # 14 m/s, stopped car 8 m ahead of the ego's front: every proposal collides within 2 s
    ego = straight(0.0, 0.0, 14.0)  # x = 28 m now
    sc = scenario(ego, others=[_stopped(28.0 + EGO_L / 2 + 8.0 + CAR_L / 2)])
    pdm = PDMClosedPlanner()
    traj = _plan(pdm, sc)
    assert pdm.last_emergency
    step = np.linalg.norm(np.diff(np.concatenate([[[28.0, 0.0]], traj.xy]), axis=0), axis=1) / 0.1
    # braking hard within 0.8 s (jerk-limited from the present acceleration, 0 here, as the closed
    # loop's tracker executes it)
    assert step[7] < 14.0 - 2.0
    assert np.all(np.diff(step) <= 1e-6)


def test_registry_names_and_errors():
    assert set(PLANNERS) == {
        "log_replay",
        "constant_velocity",
        "idm",
        "pdm_closed",
        "int2planner",
        "int2planner_hybrid",
    }
    for name in ("log_replay", "constant_velocity", "idm", "pdm_closed"):
        assert make_planner(name).name == name
    with pytest.raises(InputError, match="valid names: log_replay, constant_velocity, idm, pdm_closed"):
        make_planner("nope")
    with pytest.raises(InputError, match="--checkpoint"):
        make_planner("int2planner", "/nonexistent/ckpt")
    with pytest.raises(InputError, match="takes no checkpoint"):
        make_planner("idm", "x.ckpt")


def test_planner_options_set_config_fields_by_name_and_type():
    from int2planner.planners.registry import _type_name, parse_options, planner_config

    assert _type_name(int) == _type_name("int") == "int"  # with or without postponed annotations

    opts = parse_options(["selection=confidence", "candidates = 3", "remove_start_delay=false"])
    cfg = planner_config("int2planner_hybrid", opts)
    assert (cfg.selection, cfg.candidates, cfg.remove_start_delay) == ("confidence", 3, False)
    hybrid = make_planner("int2planner_hybrid", options={"plausible_ratio": "0.25"})
    assert hybrid.config.plausible_ratio == 0.25 and hybrid.config.selection == "progress"
    assert make_planner("pdm_closed", options={"proposal_steps": "30"}).config.proposal_steps == 30
    with pytest.raises(InputError, match="not a setting of int2planner_hybrid; valid: .*selection"):
        planner_config("int2planner_hybrid", {"selectoin": "progress"})
    with pytest.raises(InputError, match="selection must be one of"):
        planner_config("int2planner_hybrid", {"selection": "fastest"})
    with pytest.raises(InputError, match=r"candidates=many: invalid literal"):
        planner_config("int2planner_hybrid", {"candidates": "many"})
    with pytest.raises(InputError, match="planner idm has no settings"):
        make_planner("idm", options={"a": "1"})
    with pytest.raises(InputError, match="unknown planner"):  # the name is checked first
        make_planner("nope", options={"a": "1"})
    with pytest.raises(InputError, match="expected KEY=VALUE"):
        parse_options(["selection"])


def test_pdm_comfort_score_is_the_metric():
    """PDM-Closed's comfort term is the closed-loop metric itself: on bicycle rollouts that brake,
    accelerate and turn at different rates it agrees with ego_is_comfortable on every one."""
    from int2planner.dynamics import EgoStateIndex as E
    from int2planner.dynamics import KinematicBicycle
    from int2planner.metrics.closed_loop import EpisodeContext, EpisodeLog
    from int2planner.metrics.closed_loop.comfort import ego_is_comfortable
    from int2planner.scenario.containers import AgentTracks
    from scenes import road_map

    model = KinematicBicycle()
    accels = [-5.0, -3.0, 0.0, 2.0, 2.6]
    steer_rates = [0.0, 0.05, 0.3]
    rollouts = []
    for a in accels:
        for sr in steer_rates:
            st = np.array([[0.0, 0.0, 0.0, 10.0, 0.0]])
            rows = [st[0]]
            for _ in range(40):
                st = model.step(st, np.array([a]), np.array([sr]))
                rows.append(st[0])
            rollouts.append(np.stack(rows))
    full = np.stack(rollouts)  # (P, 41, 5)
    pdm = PDMClosedPlanner()._comfortable(full)
    m = road_map()
    expected = []
    for r in full:
        ego = np.zeros((len(r), len(AgentState)))
        ego[:, AgentState.X], ego[:, AgentState.Y] = r[:, E.X], r[:, E.Y]
        ego[:, AgentState.HEADING] = r[:, E.HEADING]
        ego[:, AgentState.VX] = r[:, E.SPEED] * np.cos(r[:, E.HEADING])
        ego[:, AgentState.VY] = r[:, E.SPEED] * np.sin(r[:, E.HEADING])
        agents = AgentTracks(
            ids=np.zeros(0, "<U4"),
            types=np.zeros(0, np.int8),
            length=np.zeros(0, np.float32),
            width=np.zeros(0, np.float32),
            states=np.zeros((0, len(r), len(AgentState))),
            valid=np.zeros((0, len(r)), bool),
        )
        log = EpisodeLog(
            ego=ego, ego_length=4.5, ego_width=1.9, agents=agents, expert=ego, route=np.zeros(0, int), map=m
        )
        expected.append(ego_is_comfortable(EpisodeContext(log)))
    assert pdm.tolist() == expected
    assert 0 < sum(expected) < len(expected)  # both outcomes occur
