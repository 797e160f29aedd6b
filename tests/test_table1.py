"""scripts/table1.py: the paper's Table 1 from one command, on a real (tiny) SUMO benchmark."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from int2planner.store import Dataset

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "table1.py"


def _table1():
    spec = importlib.util.spec_from_file_location("table1", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.sumo
def test_table1_scores_each_split_and_resumes(tiny_cl_ds, tmp_path):
    ds = tiny_cl_ds
    ids = Dataset(ds).ids()
    val, hard = tmp_path / "val.json", tmp_path / "hard.json"
    val.write_text(json.dumps({"kind": "val", "scenarios": ids}))
    hard.write_text(json.dumps({"kind": "hard", "scenarios": ids[:1]}))
    out = tmp_path / "t1"
    argv = ["--data", str(ds), "--val", str(val), "--hard", str(hard), "--out", str(out)]
    argv += ["--planners", "log_replay", "idm", "--workers", "1", "--max-steps", "30", "--step-budget-s", "5"]
    t1 = _table1()
    t1.main(argv)
    rows = json.loads((out / "table1.json").read_text())["rows"]
    for planner in ("log_replay", "idm"):
        for split, n in (("val", len(ids)), ("hard", 1)):
            r = rows[planner][split]
            assert r["scenarios"] == n
            assert r["Overall"] == pytest.approx((r["OL"] + r["NR-CL"] + r["R-CL"]) / 3)
            assert r["NR-CL failed"] == 0 and r["R-CL failed"] == 0
    assert rows["log_replay"]["val"]["OL"] == pytest.approx(1.0)  # the expert's plan is the log
    # the hard split's closed-loop score is the val run's score of that one scenario (one run)
    nr = json.loads((out / "idm_nonreactive.json").read_text())
    one = next(e["score"] for e in nr["per_scenario"] if e["id"] == ids[0])
    assert rows["idm"]["hard"]["NR-CL"] == pytest.approx(one)
    assert "| idm |" in (out / "table1.md").read_text()
    # a second run reuses every finished result (and gives the same table)
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("*_*.json")}
    t1.main(argv)
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*_*.json")} == before
    assert json.loads((out / "table1.json").read_text())["rows"] == rows


@pytest.mark.sumo
def test_table1_grows_a_finished_result_to_a_split_added_later(tiny_cl_ds, tmp_path):
    ds = tiny_cl_ds
    ids = Dataset(ds).ids()
    assert len(ids) >= 2
    val, hard = tmp_path / "val.json", tmp_path / "hard.json"
    val.write_text(json.dumps({"kind": "val", "scenarios": ids}))
    hard.write_text(json.dumps({"kind": "hard", "scenarios": ids[:1]}))
    out = tmp_path / "t1"
    argv = ["--data", str(ds), "--val", str(val), "--hard", str(hard), "--out", str(out)]
    argv += ["--planners", "log_replay", "--modes", "nonreactive", "--workers", "1", "--max-steps", "20"]
    t1 = _table1()
    t1.main([*argv, "--splits", "hard"])
    first = json.loads((out / "log_replay_nonreactive.json").read_text())["per_scenario"]
    assert [e["id"] for e in first] == ids[:1]
    t1.main(argv)  # now val too: only the scenarios the result lacks are simulated
    result = json.loads((out / "log_replay_nonreactive.json").read_text())
    grown = {e["id"]: e for e in result["per_scenario"]}
    assert sorted(grown) == sorted(ids)
    assert grown[ids[0]] == first[0]  # kept as it was (its timing too), not run again
    rows = json.loads((out / "table1.json").read_text())["rows"]["log_replay"]
    assert rows["val"]["scenarios"] == len(ids) and rows["val"]["NR-CL failed"] == 0
    # a finished result made with other settings is not silently mixed with new ones
    with pytest.raises(SystemExit, match="other settings"):
        t1.main([*argv[:-2], "--max-steps", "25", "--val", str(val)])
