"""`int2planner evaluate`: the JSON contract on a generated dataset, and bad input -> exit 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from int2planner.cli import main
from int2planner.scenario.containers import Route
from int2planner.store import DatasetWriter
from scenes import scenario, straight

KEYS = {
    "planner",
    "scenarios",
    "plan_ade",
    "plan_fde",
    "pred_minade6",
    "pred_minfde6",
    "miss_rate",
    "ols",
    "by_type",
    "scored",
    "failed",
}


def _write(path, scenarios, splits=None):
    w = DatasetWriter(path, source="test", settings={})
    if scenarios:
        w.add_map(scenarios[0].map)
        w.write_shard(scenarios, splits or ["val"] * len(scenarios), unit="u0")
    w.finish()
    return path


def _hand(k: int, route: bool = True):
    s = scenario(straight(5.0 + k, 0.0, 8.0))
    extra = {"scenario_id": f"s{k}", "types": ("high_magnitude_speed",)}
    if not route:
        extra["route"] = Route(np.zeros(0, np.int32), s.route.secondary, s.route.destination)
    return s.__class__(**{**s.__dict__, **extra})


def test_evaluate_hand_dataset_json(tmp_path):
    data = _write(tmp_path / "ds", [_hand(k) for k in range(3)])
    out = tmp_path / "r.json"
    assert (
        main(["evaluate", "--data", str(data), "--planner", "log_replay", "--out", str(out), "--quiet"]) == 0
    )
    r = json.loads(out.read_text())
    assert set(r) == KEYS
    assert r["scenarios"] == 3 and r["ols"] == pytest.approx(1.0) and r["plan_ade"] == 0.0
    assert r["pred_minade6"] is None and r["pred_minfde6"] is None
    assert set(r["by_type"]) == {"high_magnitude_speed"}
    assert r["by_type"]["high_magnitude_speed"]["scenarios"] == 3


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--planner", "nope"], "valid names"),
        (["--planner", "int2planner", "--checkpoint", "/nonexistent.ckpt"], "--checkpoint"),
        (["--planner", "idm", "--split", "test"], "--split test"),
        (["--planner", "idm", "--iteration", "1"], "no decoder iterations"),
        (["--planner", "int2planner", "--iteration", "9"], "iterations 1..3"),
    ],
    ids=["unknown-planner", "missing-checkpoint", "unknown-split", "iteration-rule-based", "iteration-range"],
)
def test_bad_flags_exit_2(tmp_path, capsys, args, message):
    data = _write(tmp_path / "ds", [_hand(0)])
    rc = main(["evaluate", "--data", str(data), "--out", str(tmp_path / "r.json"), "--quiet", *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and message in err[0]


def test_output_of_the_kth_decoder_iteration(tmp_path):
    """``--iteration K`` is the default output; an earlier iteration gives other plans."""
    data = _write(tmp_path / "ds", [_hand(k) for k in range(3)])
    results = {}
    for k in (None, 3, 1):  # the bundled model has K = 3
        out = tmp_path / f"r{k}.json"
        extra = [] if k is None else ["--iteration", str(k)]
        args = ["evaluate", "--data", str(data), "--planner", "int2planner", "--out", str(out), "--quiet"]
        assert main([*args, *extra]) == 0
        results[k] = json.loads(out.read_text())
    assert results[3] == results[None]
    assert results[1]["plan_ade"] != results[3]["plan_ade"]


def test_checkpoint_of_another_preset_exits_2(tmp_path, capsys):
    """The bundled (cpu preset) weights beside a tiny preset's config: a clear error, exit 2."""
    import shutil

    from int2planner.model import get_preset
    from int2planner.planners.int2planner import DEFAULT_CHECKPOINT

    run = tmp_path / "run"
    shutil.copytree(DEFAULT_CHECKPOINT, run)
    (run / "config.json").write_text(json.dumps(get_preset("tiny").to_dict()))
    data = _write(tmp_path / "ds", [_hand(0)])
    args = ["evaluate", "--data", str(data), "--planner", "int2planner", "--checkpoint", str(run)]
    assert main([*args, "--out", str(tmp_path / "r.json"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "weights do not fit the config" in err[0], err


def test_empty_dataset_exits_2(tmp_path, capsys):
    data = _write(tmp_path / "empty", [])
    rc = main(
        ["evaluate", "--data", str(data), "--planner", "idm", "--out", str(tmp_path / "r.json"), "--quiet"]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "no scenarios" in err[0]


def test_dataset_without_routes(tmp_path, capsys):
    data = _write(tmp_path / "noroute", [_hand(0, route=False)])
    args = ["evaluate", "--data", str(data), "--out", str(tmp_path / "r.json"), "--quiet", "--planner"]
    for name in ("idm", "pdm_closed"):
        assert main([*args, name]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "has no route" in err[0] and name in err[0]
    assert main([*args, "constant_velocity"]) == 0  # needs no route


def test_not_a_dataset_exits_2(tmp_path):
    rc = main(["evaluate", "--data", str(tmp_path), "--planner", "idm", "--out", str(tmp_path / "r.json")])
    assert rc == 2


@pytest.mark.sumo
def test_evaluate_generated_grid_dataset(tmp_path):
    data = tmp_path / "grid"
    gen = ["generate", "--out", str(data), "--network", "grid", "--grid-size", "3", "--warmup-s", "40"]
    assert main([*gen, "--record-s", "40", "--scenarios", "20", "--quiet"]) == 0
    results = {}
    for name in ("log_replay", "constant_velocity", "idm", "pdm_closed"):
        out = tmp_path / f"{name}.json"
        assert main(["evaluate", "--data", str(data), "--planner", name, "--out", str(out), "--quiet"]) == 0
        results[name] = r = json.loads(out.read_text())
        assert set(r) == KEYS and r["scenarios"] == 20 and r["failed"] == []
        for t, v in r["by_type"].items():
            assert set(v) == KEYS - {"planner", "by_type", "failed"}, t
            assert 0.0 <= v["ols"] <= 1.0
    assert results["log_replay"]["ols"] == pytest.approx(1.0) and results["log_replay"]["plan_ade"] == 0.0
    for name in ("constant_velocity", "idm", "pdm_closed"):
        assert results[name]["plan_ade"] > 0.0 and 0.0 < results[name]["ols"] < 1.0
    # on routes with turns and lights, route-following beats straight extrapolation
    assert results["pdm_closed"]["plan_ade"] < results["constant_velocity"]["plan_ade"]


# -- a user's planner through --planner package.module:Class ----------------------------------------

SHORT_PLANNER = """
import numpy as np

from int2planner.planners.base import Planner, Trajectory


class ShortConstantVelocity(Planner):
    \"\"\"The short-plan exploit: constant velocity cut to STEPS steps.\"\"\"

    name = "short_cv"
    STEPS = 30

    def initialize(self, initialization):
        pass

    def compute_trajectory(self, planner_input):
        st = planner_input.history.states[planner_input.ego_index, planner_input.present]
        t = (np.arange(self.STEPS) + 1) * 0.1
        poses = np.stack([st[0] + st[3] * t, st[1] + st[4] * t, np.full(self.STEPS, st[2])], -1)
        return Trajectory(poses)


class OneStep(ShortConstantVelocity):
    STEPS = 1


class FullConstantVelocity(ShortConstantVelocity):
    STEPS = 80


class NotAPlanner:
    pass
"""


def _user_module(tmp_path):
    (tmp_path / "my_planners.py").write_text(SHORT_PLANNER)
    return tmp_path


def _run_cli(cwd, *args):
    import subprocess
    import sys

    code = "import sys; from int2planner.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run(
        [sys.executable, "-c", code, *args], cwd=cwd, capture_output=True, text=True, timeout=120
    )


def test_user_planner_from_the_current_directory(tmp_path):
    """`--planner my_planners:Class` imports the module next to where the command runs (a console
    script has no current directory on sys.path) and scores it like a built-in planner."""
    data = _write(tmp_path / "ds", [_hand(k) for k in range(3)])
    cwd = _user_module(tmp_path)
    out = tmp_path / "full.json"
    r = _run_cli(
        cwd,
        "evaluate",
        "--data",
        str(data),
        "--planner",
        "my_planners:FullConstantVelocity",
        "--out",
        str(out),
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["planner"] == "my_planners:FullConstantVelocity"
    assert res["failed"] == [] and res["scored"] == 3
    assert res["plan_ade"] == pytest.approx(0.0, abs=1e-6)  # the hand scenes drive at constant velocity


@pytest.mark.parametrize("cls", ["ShortConstantVelocity", "OneStep"])
def test_short_plan_exploit_scores_zero_and_fails(tmp_path, cls):
    """A plan shorter than the evaluated horizon is never compared over its own length: each
    scenario is listed as failed (with its types) and counts 0 in OLS and as a miss."""
    data = _write(tmp_path / "ds", [_hand(k) for k in range(3)])
    cwd = _user_module(tmp_path)
    out = tmp_path / "short.json"
    r = _run_cli(
        cwd, "evaluate", "--data", str(data), "--planner", f"my_planners:{cls}", "--out", str(out), "--quiet"
    )
    assert r.returncode == 1, r.stdout + r.stderr  # nothing scored
    assert "3 failed" in r.stdout and "evaluated horizon is 80 steps" in r.stdout
    res = json.loads(out.read_text())
    assert res["ols"] == 0.0 and res["miss_rate"] == 1.0 and res["scored"] == 0
    assert res["plan_ade"] is None and res["plan_fde"] is None
    assert [f["id"] for f in res["failed"]] == ["s0", "s1", "s2"]
    assert all(f["types"] == ["high_magnitude_speed"] for f in res["failed"])
    assert res["by_type"]["high_magnitude_speed"] == {
        "scenarios": 3,
        "scored": 0,
        "plan_ade": None,
        "plan_fde": None,
        "pred_minade6": None,
        "pred_minfde6": None,
        "miss_rate": 1.0,
        "ols": 0.0,
    }


def test_failed_scenarios_count_zero_in_the_mean(tmp_path, monkeypatch):
    """One failed scenario of three: OLS is the mean with a 0 for it, ADE the mean over the two
    scored ones."""
    from int2planner.metrics.evaluate import evaluate_planner
    from int2planner.planners.simple import ConstantVelocityPlanner

    class FailsOnS1(ConstantVelocityPlanner):
        def compute_trajectory(self, planner_input):
            if self._k == 1:  # the second scenario
                self._k += 1
                raise RuntimeError("boom")
            self._k += 1
            return super().compute_trajectory(planner_input)

    p = FailsOnS1()
    p._k = 0
    scen = [_hand(k) for k in range(3)]
    r = evaluate_planner(scen, p, "fails", progress=False)
    good = evaluate_planner([scen[0], scen[2]], ConstantVelocityPlanner(), "cv", progress=False)
    assert r["failed"] == [
        {"id": "s1", "types": ["high_magnitude_speed"], "error": "planner raised RuntimeError: boom"}
    ]
    assert r["scored"] == 2 and r["scenarios"] == 3
    assert r["ols"] == pytest.approx(good["ols"] * 2 / 3)
    assert r["plan_ade"] == pytest.approx(good["plan_ade"])
    assert r["miss_rate"] == pytest.approx((good["miss_rate"] * 2 + 1) / 3)


@pytest.mark.parametrize(
    ("target", "message"),
    [
        ("my_planners:NotAPlanner", "made a NotAPlanner, not an int2planner.planners.base.Planner"),
        ("my_planners:Missing", "my_planners has no attribute Missing"),
        ("no_such_module_xyz:Planner", "cannot import no_such_module_xyz"),
        ("my_planners:", "expected package.module:Class"),
    ],
)
def test_bad_user_planner_exits_2(tmp_path, target, message):
    data = _write(tmp_path / "ds", [_hand(0)])
    cwd = _user_module(tmp_path)
    r = _run_cli(cwd, "evaluate", "--data", str(data), "--planner", target, "--out", str(tmp_path / "x.json"))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], r.stderr


def test_readme_user_planner_example(tmp_path):
    """The README's complete example planner is examples/route_cruise.py, and the README's command
    runs it through `evaluate`."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    example = (root / "examples" / "route_cruise.py").read_text()
    section = readme.split("### Your own planner", 1)[1]
    block = section.split("```python\n", 1)[1].split("```", 1)[0]
    assert block == example
    data = _write(tmp_path / "ds", [_hand(k) for k in range(3)])
    out = tmp_path / "rc.json"
    r = _run_cli(
        root / "examples",
        "evaluate",
        "--data",
        str(data),
        "--planner",
        "route_cruise:RouteCruise",
        "--out",
        str(out),
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["scored"] == 3 and res["plan_ade"] < 0.5  # the hand scenes drive along their lane
