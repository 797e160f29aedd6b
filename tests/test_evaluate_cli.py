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
        assert set(r) == KEYS and r["scenarios"] == 20
        for t, v in r["by_type"].items():
            assert set(v) == KEYS - {"planner", "by_type"}, t
            assert 0.0 <= v["ols"] <= 1.0
    assert results["log_replay"]["ols"] == pytest.approx(1.0) and results["log_replay"]["plan_ade"] == 0.0
    for name in ("constant_velocity", "idm", "pdm_closed"):
        assert results[name]["plan_ade"] > 0.0 and 0.0 < results[name]["ols"] < 1.0
    # on routes with turns and lights, route-following beats straight extrapolation
    assert results["pdm_closed"]["plan_ade"] < results["constant_velocity"]["plan_ade"]
