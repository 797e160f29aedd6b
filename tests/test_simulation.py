"""Closed-loop simulation in SUMO: log replay scores high, reactive mode runs, failures are
recorded, interrupted runs resume, workers and Ray give the same results, splits."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from int2planner.cli import main
from int2planner.planners.base import Planner, Trajectory
from int2planner.planners.simple import LogReplayPlanner
from int2planner.scenario.types import AgentState
from int2planner.simulation.episode import EpisodeConfig
from int2planner.simulation.runner import PlannerSpec, SimulateConfig, run_simulation, sidecar_path

pytestmark = pytest.mark.sumo

METRIC_KEYS = {
    "no_ego_at_fault_collisions",
    "drivable_area_compliance",
    "driving_direction_compliance",
    "ego_is_making_progress",
    "ego_progress",
    "time_to_collision_within_bound",
    "speed_limit_compliance",
    "ego_is_comfortable",
}


@pytest.fixture(scope="module")
def cl_ds(tmp_path_factory):
    out = tmp_path_factory.mktemp("cl") / "ds"
    args = ["generate", "--out", str(out), "--network", "grid", "--seed", "4", "--scenarios", "3"]
    args += ["--horizon-s", "15", "--grid-size", "3", "--warmup-s", "40", "--record-s", "60", "--quiet"]
    args += ["--ego-types", "car,bus,truck"]  # the windows these tests were written on
    assert main(args) == 0
    return out


class RaisingPlanner(Planner):
    def initialize(self, initialization) -> None:
        pass

    def compute_trajectory(self, planner_input) -> Trajectory:
        raise RuntimeError("boom")


class NaNPlanner(RaisingPlanner):
    def compute_trajectory(self, planner_input) -> Trajectory:
        t = Trajectory.__new__(Trajectory)  # bypasses the container's own validation
        object.__setattr__(t, "poses", np.full((80, 3), np.nan))
        object.__setattr__(t, "dt", 0.1)
        return t


class EmptyPlanner(RaisingPlanner):
    def compute_trajectory(self, planner_input) -> Trajectory:
        return Trajectory(np.zeros((0, 3)))


class SlowPlanner(LogReplayPlanner):
    """Computes for 0.06 s of CPU time per step."""

    def compute_trajectory(self, planner_input) -> Trajectory:
        t = time.process_time()
        while time.process_time() - t < 0.06:
            pass
        return super().compute_trajectory(planner_input)


class WaitingPlanner(LogReplayPlanner):
    """Waits 0.3 s per step without computing (what a starved process looks like from outside)."""

    def compute_trajectory(self, planner_input) -> Trajectory:
        time.sleep(0.3)
        return super().compute_trajectory(planner_input)


class OffRoadPlanner(RaisingPlanner):
    """Steers the ego off the road: straight on at 5 m/s, square to its start heading, across
    lanes and kerbs, so that SUMO leaves it off every lane. (Placing such an ego again segfaulted
    libsumo 1.28 after one particular learned plan; this plan does not reproduce the crash, the
    test checks that the ego leaves SUMO.)"""

    step_m = 0.5  # per 0.1 s

    def initialize(self, initialization) -> None:
        self.heading: float | None = None

    def compute_trajectory(self, planner_input) -> Trajectory:
        s = planner_input.history.states[planner_input.ego_index, -1]
        x, y, h = s[AgentState.X], s[AgentState.Y], s[AgentState.HEADING]
        if self.heading is None:
            self.heading = float(h + 0.5 * np.pi)
        d = self.step_m * np.arange(1, 81)
        return Trajectory(
            np.stack(
                [x + d * np.cos(self.heading), y + d * np.sin(self.heading), np.full(80, self.heading)],
                axis=1,
            )
        )


CALLS = {"n": 0}


class InterruptSecond(LogReplayPlanner):
    """Log replay that interrupts the run (like Ctrl-C) when the second scenario starts."""

    def initialize(self, initialization) -> None:
        CALLS["n"] += 1
        if CALLS["n"] == 2:
            raise KeyboardInterrupt
        super().initialize(initialization)


def _run(ds, out, planner="log_replay", mode="nonreactive", extra=(), code=0):
    args = ["simulate", "--data", str(ds), "--planner", planner, "--mode", mode, "--out", str(out), "--quiet"]
    if code == 0:
        assert main([*args, *extra]) == 0
    else:  # a run in which every scenario failed exits 1, its results written
        with pytest.raises(SystemExit) as e:
            main([*args, *extra])
        assert e.value.code == code
    return json.loads(out.read_text())


def test_log_replay_nonreactive_scores_high(cl_ds, tmp_path):
    r = _run(cl_ds, tmp_path / "lr.json")
    assert r["planner"] == "log_replay" and r["mode"] == "nonreactive" and r["scenarios"] == 3
    assert set(r["metrics"]) == METRIC_KEYS and r["failed"] == []
    assert {"id", "types", "score", *METRIC_KEYS} <= set(r["per_scenario"][0])
    assert r["score"] >= 0.9, r["per_scenario"]
    assert all(e["steps"] == 150 for e in r["per_scenario"])
    assert (
        r["metrics"]["no_ego_at_fault_collisions"] == 1.0 and r["metrics"]["drivable_area_compliance"] == 1.0
    )
    assert r["wall_s"] > 0 and r["steps_per_s"] > 0
    assert not sidecar_path(tmp_path / "lr.json").exists()


def test_reactive_mode_runs(cl_ds, tmp_path):
    r = _run(cl_ds, tmp_path / "r.json", mode="reactive", extra=["--max-steps", "60"])
    assert r["mode"] == "reactive" and r["failed"] == [] and r["scenarios"] == 3
    assert 0.0 <= r["score"] <= 1.0
    assert all(e["steps"] == 60 for e in r["per_scenario"])
    cv = _run(
        cl_ds, tmp_path / "cv.json", planner="constant_velocity", mode="reactive", extra=["--limit", "1"]
    )
    assert cv["failed"] == [] and cv["per_scenario"][0]["steps"] == 150


@pytest.mark.parametrize(
    ("planner", "reason"),
    [
        ("test_simulation:RaisingPlanner", "RuntimeError: boom"),
        ("test_simulation:NaNPlanner", "non-finite"),
        ("test_simulation:EmptyPlanner", "empty trajectory"),
        ("test_simulation:SlowPlanner", "over the budget"),
    ],
    ids=["raises", "nan", "empty", "too-slow"],
)
def test_failing_planner_is_recorded(cl_ds, tmp_path, planner, reason):
    extra = ["--limit", "1", "--step-budget-s", "0.05"]
    r = _run(cl_ds, tmp_path / "f.json", planner=planner, extra=extra, code=1)
    assert r["scenarios"] == 1 and r["score"] == 0.0 and r["per_scenario"] == []
    (f,) = r["failed"]
    assert f["error"].startswith("planner:") and reason in f["error"], f


@pytest.mark.parametrize(("clock", "fails"), [("wall", True), ("compute", False)])
def test_the_budget_clock_tells_a_waiting_planner_from_a_slow_one(cl_ds, tmp_path, clock, fails):
    # 0.3 s of waiting per step against a 0.2 s budget: over it in wall time (nuPlan's rule), within
    # it in compute time (min of wall and the thread's CPU time), which a starved process on a
    # shared machine does not fail; SlowPlanner's 0.06 s of computing against 0.05 s fails either
    # way (test above, default clock)
    extra = ["--limit", "1", "--max-steps", "3", "--step-budget-s", "0.2", "--budget-clock", clock]
    r = _run(
        cl_ds, tmp_path / "w.json", planner="test_simulation:WaitingPlanner", extra=extra, code=int(fails)
    )
    assert len(r["failed"]) == int(fails)
    if fails:
        assert "(wall time), over the budget" in r["failed"][0]["error"]
    assert r["settings"]["budget_clock"] == clock


def test_progress_bar_counts_scenarios_with_the_running_score(cl_ds, tmp_path, capsys):
    config = SimulateConfig(
        data=cl_ds,
        planner=PlannerSpec("test_simulation:RaisingPlanner", None),
        episode=EpisodeConfig(max_steps=5),
        scenario_ids=tuple(_ids(cl_ds)[:2]),
    )
    run_simulation(config, tmp_path / "bar.json", progress=True)
    err = capsys.readouterr().err
    assert "2/2" in err and "score 0.000, 2 failed" in err  # failed scenarios count 0
    assert err.count(": failed: planner:") == 2 and "RuntimeError: boom" in err
    # --quiet: nothing at all before the one result line
    assert (
        main(
            [
                "simulate",
                "--data",
                str(cl_ds),
                "--planner",
                "log_replay",
                "--limit",
                "1",
                "--max-steps",
                "5",
                "--out",
                str(tmp_path / "q.json"),
                "--quiet",
            ]
        )
        == 0
    )
    out = capsys.readouterr()
    assert out.err == "" and out.out.count("\n") == 1 and "score" in out.out


@pytest.mark.parametrize("mode", ["nonreactive", "reactive"])
def test_an_ego_steered_off_the_lanes_leaves_sumo(cl_ds, tmp_path, mode):
    # a subprocess, so that a libsumo segfault fails this test rather than killing pytest
    out = tmp_path / "spin.json"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), *sys.path])}
    cmd = [sys.executable, "-m", "int2planner.cli", "simulate", "--data", str(cl_ds), "--mode", mode]
    cmd += ["--planner", "test_simulation:OffRoadPlanner", "--out", str(out), "--quiet"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads(out.read_text())
    assert r["failed"] == [] and all(e["steps"] == 150 for e in r["per_scenario"])
    assert any(e["details"]["ego_left_sumo"] for e in r["per_scenario"])
    assert r["metrics"]["drivable_area_compliance"] < 1.0


def test_resume_after_interruption(cl_ds, tmp_path):
    out = tmp_path / "res.json"
    config = SimulateConfig(data=cl_ds, planner=PlannerSpec("test_simulation:InterruptSecond"))
    CALLS["n"] = 0
    with pytest.raises(KeyboardInterrupt):
        run_simulation(config, out)
    side = sidecar_path(out)
    lines = [json.loads(x) for x in side.read_text().splitlines()]
    finished = [x for x in lines if "id" in x]
    assert len(finished) == 1 and not out.exists()  # the first scenario only
    assert lines[-1] == {"aborted": lines[-2]["started"]}  # the interrupted one is marked for redoing
    first = finished[0]
    with side.open("a") as f:
        f.write('{"id": "torn')  # a writer killed mid-line
    result = run_simulation(config, out)
    assert CALLS["n"] == 4  # 1 done + 1 interrupted + the 2 left; the first was not redone
    assert result["scenarios"] == 3 and result["failed"] == []
    assert next(e for e in result["per_scenario"] if e["id"] == first["id"]) == first
    assert not side.exists()


def test_a_process_that_died_in_a_scenario_fails_it_on_resume(cl_ds, tmp_path):
    """A segfault in libsumo kills the process without any Python handler running: the scenario is
    left 'started', followed by faulthandler's report; the resumed run records it as failed
    instead of crashing on it again."""
    from int2planner.simulation.runner import _append_line

    out = tmp_path / "res.json"
    ids = tuple(_ids(cl_ds)[:2])
    config = SimulateConfig(
        data=cl_ds, planner=PlannerSpec("log_replay"), episode=EpisodeConfig(max_steps=10), scenario_ids=ids
    )
    side = sidecar_path(out)
    _append_line(side, {"header": config.header()})
    _append_line(side, {"started": ids[0]})  # ... and then the process died
    with side.open("ab") as f:
        f.write(b"Fatal Python error: Segmentation fault\n\nCurrent thread 0x7f (most recent call first):\n")
    result = run_simulation(config, out)
    assert [f["id"] for f in result["failed"]] == [ids[0]]
    assert "died" in result["failed"][0]["error"]
    assert [e["id"] for e in result["per_scenario"]] == [ids[1]]


def test_two_workers_match_one(cl_ds, tmp_path):
    ids = tuple(sorted(json.loads((cl_ds / "manifest.json").read_text()) and _ids(cl_ds))[:2])
    results = []
    for workers in (1, 2):
        config = SimulateConfig(
            data=cl_ds,
            planner=PlannerSpec("idm"),
            episode=EpisodeConfig(max_steps=40),
            workers=workers,
            scenario_ids=ids,
        )
        results.append(run_simulation(config, tmp_path / f"w{workers}.json"))
    by_id = [{e["id"]: e["score"] for e in r["per_scenario"]} for r in results]
    assert by_id[0] == by_id[1] and len(by_id[0]) == 2


def _ids(ds):
    from int2planner.store import Dataset

    return Dataset(ds).ids()


def test_ray_backend_local_cluster(cl_ds, tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        config = SimulateConfig(
            data=cl_ds,
            planner=PlannerSpec("log_replay"),
            episode=EpisodeConfig(max_steps=20),
            ray_address="local",
            scenario_ids=tuple(_ids(cl_ds)[:1]),
        )
        r = run_simulation(config, tmp_path / "ray.json")
    finally:
        ray.shutdown()
    assert r["scenarios"] == 1 and r["failed"] == [] and r["score"] > 0.5


def test_splits_val_and_hard(cl_ds, tmp_path):
    val = tmp_path / "val.json"
    assert (
        main(["split", "--data", str(cl_ds), "--out", str(val), "--kind", "val", "--from-split", "all"]) == 0
    )
    v = json.loads(val.read_text())
    assert v["kind"] == "val" and sorted(v["scenarios"]) == sorted(_ids(cl_ds))
    assert main(["split", "--data", str(cl_ds), "--out", str(val), "--kind", "hard"]) == 2  # needs --result
    fake = {
        "planner": "pdm_closed",
        "per_scenario": [
            {"id": i, "types": ["stationary_in_traffic"], "score": s} for i, s in zip("abc", (0.9, 0.1, 0.5))
        ],
        "failed": [{"id": "d", "error": "x"}],
    }
    (tmp_path / "pdm.json").write_text(json.dumps(fake))
    hard = tmp_path / "hard.json"
    args = ["split", "--data", str(cl_ds), "--out", str(hard), "--kind", "hard", "--per-type", "2"]
    assert main([*args, "--result", str(tmp_path / "pdm.json")]) == 0
    h = json.loads(hard.read_text())
    assert h["by_type"] == {"stationary_in_traffic": ["b", "c"]} or h["by_type"]["stationary_in_traffic"] == [
        "b",
        "c",
    ]
    # a split restricts simulate to its scenarios
    r = _run(cl_ds, tmp_path / "s.json", extra=["--split", str(val), "--max-steps", "10", "--limit", "1"])
    assert r["scenarios"] == 1


def test_simulate_bad_input_exits_2(cl_ds, tmp_path):
    assert (
        main(["simulate", "--data", str(cl_ds), "--planner", "nope", "--out", str(tmp_path / "x.json")]) == 2
    )
    bad = ["simulate", "--data", str(cl_ds), "--planner", "pdm_closed", "--out", str(tmp_path / "y.json")]
    assert main([*bad, "--planner-option", "nope=1"]) == 2
    assert not (tmp_path / "y.json").exists()


def test_planner_options_are_part_of_the_resume_header_only_when_set(tmp_path):
    plain = SimulateConfig(data=tmp_path, planner=PlannerSpec("pdm_closed"))
    assert "planner_options" not in plain.header()  # results made before options existed resume
    tuned = SimulateConfig(
        data=tmp_path, planner=PlannerSpec("pdm_closed", options=(("proposal_steps", "30"),))
    )
    assert tuned.header()["planner_options"] == {"proposal_steps": "30"}
    assert tuned.planner.build().config.proposal_steps == 30


@pytest.mark.parametrize(
    ("settings", "restart", "message"),
    [({"horizon_s": 8}, False, "15 s"), ({}, False, "no SUMO state"), ({}, True, "no SUMO network")],
    ids=["8s-windows", "no-state", "no-network"],
)
def test_a_dataset_that_cannot_be_simulated_exits_2_before_starting(
    tmp_path, capsys, settings, restart, message
):
    import dataclasses

    from int2planner.scenario.containers import SimRestart
    from int2planner.store import DatasetWriter
    from scenes import scenario, straight

    sc = scenario(straight(5, 0, 8))
    if restart:
        sc = dataclasses.replace(sc, restart=SimRestart(1.0, b"state"))
    w = DatasetWriter(tmp_path / "ds", source="sumo", settings=settings)
    w.add_map(sc.map)
    w.write_shard([sc], ["val"], unit="u0")
    w.finish()
    args = ["simulate", "--data", str(tmp_path / "ds"), "--planner", "idm", "--out", str(tmp_path / "r.json")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "r.json").exists()


def test_jittery_log_replay_scores_close_to_log_replay(cl_ds, tmp_path):
    """The tracker, not the jitter, must decide: 0.2 m of jitter on the expert's plan costs little.

    Comfort is left out of the comparison: fresh jitter at every step does make the ride rougher
    (the tracker's acceleration varies by a few tenths of a m/s^2 from step to step), and nuPlan's
    comfort method, which smooths the state's acceleration over only 8 frames, sees that in
    scenarios whose expert is near a bound (docs/closed_loop.md)."""
    from int2planner.metrics.closed_loop import combine

    clean = _run(cl_ds, tmp_path / "lr.json")
    noisy = _run(cl_ds, tmp_path / "jit.json", planner="int2planner.planners.diagnostic:JitteryLogReplay")
    assert noisy["failed"] == []

    def without_comfort(entry):
        return combine({**entry, "ego_is_comfortable": 1.0})

    n = len(clean["per_scenario"])
    clean_nc = sum(map(without_comfort, clean["per_scenario"])) / n
    noisy_nc = sum(map(without_comfort, noisy["per_scenario"])) / n
    assert noisy_nc >= clean_nc - 0.05, (noisy["per_scenario"], clean_nc)
    for a, b in zip(noisy["per_scenario"], clean["per_scenario"]):
        assert a["ego_progress"] >= 0.9 * b["ego_progress"]
        assert a["drivable_area_compliance"] == b["drivable_area_compliance"]
