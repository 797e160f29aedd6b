"""``int2planner render`` and :func:`render_scenario` on hand-made scenes with known answers
(tests/scenes.py): what the legend lists, what the view contains, the paper's Fig. 4 elements of
the learned planner (route intention points, the three most confident plans)."""

from __future__ import annotations

import numpy as np
import pytest

from int2planner.cli import main
from int2planner.geometry import arc_length, interp_polyline
from int2planner.planners.registry import make_planner
from int2planner.scenario.lanegraph import route_polyline
from int2planner.scenario.types import AgentType, TrafficLightState
from int2planner.store import DatasetWriter
from int2planner.viz.plans import NO_ROUTE, plan_scenario
from int2planner.viz.render import render_scenario
from scenes import road_map, scenario, straight, track

SPEED = 12.0  # the ego at t0 (step 20) is at x = 5 + 24 = 29 on A_0, 96 m of logged future ahead


def _ped(x: float, y0: float) -> np.ndarray:
    """A pedestrian walking north at 1.2 m/s."""
    t = np.arange(101) * 0.1
    return track(np.stack([np.full_like(t, x), y0 + 1.2 * t], axis=1))


def _straight_scene(pedestrian: bool = False, lights: dict[str, int] | None = None, secondary=()):
    others = [(straight(60, 3.5, 6.0), AgentType.CAR, 4.5, 1.9)]
    if pedestrian:
        others.append((_ped(50.0, -6.0), AgentType.PEDESTRIAN, 0.5, 0.5))
    return scenario(straight(5, 0, SPEED), others=others, lights=lights, secondary=list(secondary))


def _turn_scene():
    """The ego turns left A_1 -> :J_L -> C_0 at 12 m/s: its logged future ends far north."""
    m = road_map()
    pts = route_polyline(m, [m.lane_index[k] for k in ("A_1", ":J_L", "C_0")])
    s = arc_length(pts)
    xy = interp_polyline(pts, s, 50.0 + SPEED * np.arange(101) * 0.1)
    return scenario(track(xy), primary=["A_1", ":J_L", "C_0"])


def _inside(view, pts: np.ndarray) -> bool:
    x0, x1, y0, y1 = view
    p = np.asarray(pts).reshape(-1, 2)
    return bool(np.all((p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)))


@pytest.fixture(scope="module")
def learned():
    return make_planner("int2planner")


def test_legend_lists_only_what_is_drawn(tmp_path):
    plain = render_scenario(_straight_scene(), tmp_path / "a.png")
    assert (tmp_path / "a.png").stat().st_size > 10_000
    labels = set(plain.legend_labels)
    assert {"ego", "car", "ego history", "primary route"} <= labels
    assert "pedestrian" not in labels and "secondary routes" not in labels
    assert not any(k.startswith("traffic light") for k in labels) and plain.light_states == ()
    assert not any("intention" in k or k.startswith("plan") for k in labels)

    lights = {
        ":J_0": TrafficLightState.RED,
        ":J_1": TrafficLightState.GREEN,
        ":J_L": TrafficLightState.UNKNOWN,
    }
    full = render_scenario(
        _straight_scene(pedestrian=True, lights=lights, secondary=[["A_1", ":J_1", "B_1"]]),
        tmp_path / "b.png",
    )
    labels = set(full.legend_labels)
    assert {"pedestrian", "secondary routes", "traffic light: red", "traffic light: green"} <= labels
    assert "traffic light: yellow" not in labels  # no light is yellow; the unknown one is not drawn
    assert full.light_states == ("red", "green")
    assert len(full.legend_labels) == len(set(full.legend_labels))


def test_view_fits_the_logged_future_unless_a_radius_is_given(tmp_path):
    sc = _turn_scene()
    c = sc.current_index
    fut = sc.agents.xy[0, c:]
    assert np.ptp(fut[:, 1]) > 60  # the future leaves a 70 m square centred on the ego
    s = render_scenario(sc, tmp_path / "t.png")
    assert _inside(s.view, sc.agents.xy[0])  # history and the whole logged future
    fixed = render_scenario(sc, tmp_path / "r.png", radius_m=20.0)
    x, y = sc.agents.xy[0, c]
    assert np.allclose(fixed.view, (x - 20, x + 20, y - 20, y + 20))


@pytest.mark.parametrize("name", ["constant_velocity", "idm", "log_replay"])
def test_a_single_trajectory_planner_draws_its_plan_alone(tmp_path, name):
    sc = _turn_scene() if name == "log_replay" else _straight_scene()
    plan = plan_scenario(make_planner(name), sc)
    s = render_scenario(sc, tmp_path / "p.png", plan=plan)
    assert s.planner == name and s.plan_labels == (f"{name} plan",) and s.plan_confidences == ()
    assert s.num_intention_points == 0 and f"{name} plan" in s.legend_labels
    assert _inside(s.view, plan.plans[0]) and _inside(s.view, sc.agents.xy[0, sc.current_index :])


def test_int2planner_draws_route_intention_points_and_three_ranked_plans(tmp_path, learned):
    sc = _straight_scene(pedestrian=True, secondary=[["A_1", ":J_1", "B_1"]])
    plan = plan_scenario(learned, sc)
    s = render_scenario(sc, tmp_path / "fig4.png", plan=plan)
    feats = learned.config.features
    # the bundled model samples every 4 m over 100 m from the ego's projection: 26 points on the
    # primary route (y = 0), then the parallel secondary route (y = 3.5) up to 48 in all
    assert (feats.intention_spacing_m, feats.intention_range_m, feats.num_ego_intentions) == (4.0, 100.0, 48)
    assert s.num_primary_intentions == 26 and s.num_secondary_intentions == 48 - 26
    assert s.num_intention_points == int(learned.last.ego_intention_valid.sum())
    pts, routes = plan.intention_points, plan.intention_route
    assert np.allclose(pts[routes == 0, 1], 0.0, atol=1e-3)
    assert np.allclose(pts[routes == 1, 1], 3.5, atol=1e-3)
    assert {"primary intention points", "secondary intention points"} <= set(s.legend_labels)
    # exactly the three most confident plans, labelled with sorted confidences that sum to <= 1
    conf = np.array(s.plan_confidences)
    assert len(s.plan_labels) == 3 and len(conf) == 3
    assert np.all(np.diff(conf) <= 0) and conf.sum() <= 1 + 1e-6 and np.all(conf > 0)
    assert s.plan_labels == tuple(f"plan {k + 1} ({c:.2f})" for k, c in enumerate(conf))
    assert np.allclose(conf, np.sort(plan.scores)[::-1][:3])
    assert [lab for lab in s.legend_labels if lab.startswith("plan ")] == list(s.plan_labels)
    top = plan.ranked(3)
    assert np.all(routes[top] != NO_ROUTE)
    assert _inside(s.view, plan.plans[top]) and _inside(s.view, sc.agents.xy[0])
    assert s.num_predicted_agents >= 1 and "predicted modes (alpha: probability)" in s.legend_labels
    assert "pedestrian" in s.legend_labels


def _dataset(root):
    w = DatasetWriter(root, source="test", settings={"root": str(root)})
    sc = _straight_scene(lights={":J_0": TrafficLightState.RED})
    sc = sc.__class__(**{**sc.__dict__, "scenario_id": "s0"})
    w.add_map(sc.map)
    w.write_shard([sc], ["val"], unit="u0")
    w.finish()
    return root


def test_render_cli_with_a_planner_and_its_input_errors(tmp_path, capsys):
    data = _dataset(tmp_path / "ds")
    png = tmp_path / "x.png"
    assert (
        main(
            ["render", "--data", str(data), "--scenario", "s0", "--out", str(png), "--planner", "int2planner"]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert png.stat().st_size > 10_000 and out.startswith(f"wrote {png} (plans ")
    base = ["render", "--data", str(data), "--out", str(png)]
    bad = {
        "unknown scenario": [*base, "--scenario", "nope"],
        "bad planner": [*base, "--scenario", "s0", "--planner", "nope"],
        "checkpoint for a rule-based planner": [
            *base,
            "--scenario",
            "s0",
            "--planner",
            "idm",
            "--checkpoint",
            "x",
        ],
        "checkpoint without planner": [*base, "--scenario", "s0", "--checkpoint", "x"],
        "missing checkpoint": [*base, "--scenario", "s0", "--planner", "int2planner", "--checkpoint", "nope"],
        "radius": [*base, "--scenario", "s0", "--radius", "0"],
        "not a png": ["render", "--data", str(data), "--scenario", "s0", "--out", str(tmp_path / "x.jpg")],
    }
    for why, argv in bad.items():
        assert main(argv) == 2, why
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and "\n" not in err, (why, err)
