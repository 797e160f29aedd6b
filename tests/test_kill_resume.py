"""``kill -9`` of ``generate`` and ``simulate`` (the real command line, in a subprocess) at a fixed
and at a seeded random point, then the same command again: the result equals an uninterrupted
run's, and no process of the killed run is left behind (pool workers, multiprocessing's resource
tracker, SUMO tools, DataLoader workers: they end with their parent, ``int2planner.procs``)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from int2planner.cli import main
from int2planner.planners.simple import LogReplayPlanner
from int2planner.store import Dataset

pytestmark = [
    pytest.mark.sumo,
    pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc"),
]
TESTS = Path(__file__).resolve().parent
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join([str(TESTS), *sys.path])}
CLI = [sys.executable, "-m", "int2planner.cli"]
# three SUMO runs of 334 windows (at most 500 per run): two in parallel, then the third
GENERATE = ["generate", "--network", "grid", "--seed", "5", "--scenarios", "1001", "--grid-size", "3"]
GENERATE += ["--warmup-s", "40", "--record-s", "40", "--quiet", "--workers", "2"]
SEED = 20240611
GONE_WITHIN_S = 5.0


# -- processes (Linux /proc) ----------------------------------------------------------------------


def _processes() -> dict[int, tuple[int, str]]:
    """pid -> (parent pid, command line) of every live process (zombies left out)."""
    out = {}
    for p in Path("/proc").glob("[0-9]*"):
        try:
            state, ppid = p.joinpath("stat").read_text().rsplit(")", 1)[1].split()[:2]
            cmd = p.joinpath("cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, ValueError, IndexError):
            continue
        if state not in ("Z", "X"):
            out[int(p.name)] = (int(ppid), cmd)
    return out


def _descendants(root: int) -> set[int]:
    procs = _processes()
    found, todo = set(), [root]
    while todo:
        parent = todo.pop()
        for pid, (ppid, _) in procs.items():
            if ppid == parent and pid not in found:
                found.add(pid)
                todo.append(pid)
    return found


def _children_running(parent: int, text: str) -> list[int]:
    return [pid for pid, (ppid, cmd) in _processes().items() if ppid == parent and text in cmd]


def _survivors(pids: set[int], mentioning: str, within_s: float) -> dict[int, str]:
    """Those of ``pids`` (and processes whose command line holds ``mentioning``) still alive
    after ``within_s`` seconds of waiting for them."""
    deadline = time.monotonic() + within_s
    while True:
        procs = _processes()
        left = {p: procs[p][1] for p in pids if p in procs}
        left |= {p: cmd for p, (_, cmd) in procs.items() if mentioning in cmd and p != os.getpid()}
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.05)


def _kill_when(proc: subprocess.Popen, ready: Callable[[], bool], what: str) -> set[int]:
    """SIGKILL ``proc`` once ``ready()``; returns the processes it had started (all generations)."""
    deadline = time.monotonic() + 300
    while not ready():
        assert proc.poll() is None, f"the command ended before {what}"
        assert time.monotonic() < deadline, f"no {what} after 300 s"
        time.sleep(0.005)
    tree = _descendants(proc.pid)
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=60) == -signal.SIGKILL
    return tree


def _start(args: list[str], log: Path) -> subprocess.Popen:
    with log.open("wb") as err:
        return subprocess.Popen([*CLI, *args], env=ENV, stdout=subprocess.DEVNULL, stderr=err)


def _run(args: list[str]) -> subprocess.CompletedProcess:
    r = subprocess.run([*CLI, *args], env=ENV, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


# -- generate -------------------------------------------------------------------------------------


def _digest(obj: Any, h: Any) -> None:
    """Feed every field of a (nested) dataclass, its arrays byte for byte, into ``h``."""
    if dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            h.update(f.name.encode())
            _digest(getattr(obj, f.name), h)
    elif isinstance(obj, np.ndarray):
        h.update(f"{obj.dtype}{obj.shape}".encode())
        h.update(np.ascontiguousarray(obj).tobytes())
    elif isinstance(obj, list | tuple):
        for x in obj:
            _digest(x, h)
    elif isinstance(obj, dict):
        for k in sorted(obj):
            h.update(repr(k).encode())
            _digest(obj[k], h)
    else:
        h.update(repr(obj).encode())


def _content(path: Path) -> dict[str, Any]:
    """What a resumed dataset must share with an uninterrupted one: ids, counts, splits, types
    and a hash of everything each scenario holds."""
    ds = Dataset(path)
    info = ds.info()
    digests = {}
    for s in ds:
        h = hashlib.sha256()
        _digest(s, h)
        digests[s.scenario_id] = h.hexdigest()
    return {
        "ids": sorted(ds.ids()),
        "info": {k: info[k] for k in ("complete", "scenarios", "types", "splits", "maps", "shards")},
        "by_split": {split: sorted(ds.scenario_types(split)) for split in info["splits"]},
        "digests": digests,
    }


@pytest.fixture(scope="module")
def straight_generate(tmp_path_factory) -> tuple[dict[str, Any], float]:
    """An uninterrupted run's content and wall time."""
    out = tmp_path_factory.mktemp("straight") / "ds"
    t0 = time.monotonic()
    _run([*GENERATE, "--out", str(out)])
    return _content(out), time.monotonic() - t0


def _shards(out: Path) -> list[Path]:
    return list((out / "shards").glob("shard_*.npz"))


@pytest.mark.parametrize("when", ["first-shard", "random"])
def test_generate_killed_then_rerun_equals_an_uninterrupted_run(straight_generate, tmp_path, when):
    straight, wall = straight_generate
    assert straight["info"]["shards"] == 3 and straight["info"]["scenarios"] == 1001
    out = tmp_path / "ds"
    proc = _start([*GENERATE, "--out", str(out)], tmp_path / "stderr")
    workers_at: list[float] = []

    def workers_up() -> bool:
        if not workers_at and len(_children_running(proc.pid, "multiprocessing.spawn")) == 2:
            workers_at.append(time.monotonic())
        return bool(workers_at)

    if when == "first-shard":
        ready = lambda: workers_up() and bool(_shards(out))  # noqa: E731
    else:  # a seeded point after the workers started, well before the run would end
        delay = random.Random(SEED).uniform(0.2, 0.5) * wall
        ready = lambda: workers_up() and time.monotonic() - workers_at[0] >= delay  # noqa: E731
    tree = _kill_when(proc, ready, f"kill point {when}")
    assert len(tree) >= 3  # 2 workers and the resource tracker at least
    assert not _survivors(tree, str(out), GONE_WITHIN_S)
    assert not json.loads((out / "manifest.json").read_text())["complete"]  # killed mid-run
    assert len(_shards(out)) < 3
    _run([*GENERATE, "--out", str(out)])
    assert _content(out) == straight
    assert not _survivors(set(), str(out), 0.0)


# -- simulate -------------------------------------------------------------------------------------

SIMULATE = ["simulate", "--planner", "idm", "--max-steps", "60", "--quiet"]
VOLATILE = {"wall_s", "timing"}  # per scenario; the run's wall_s, steps_per_s, time_share too


@pytest.fixture(scope="module")
def sim_ds(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "ds"
    args = ["generate", "--out", str(out), "--network", "grid", "--seed", "4", "--scenarios", "6"]
    args += ["--horizon-s", "15", "--grid-size", "3", "--warmup-s", "40", "--record-s", "60", "--quiet"]
    assert main(args) == 0
    return out


def _scores(result: dict[str, Any]) -> dict[str, Any]:
    """A result without its timings: per-scenario scores, metrics and details, and the means."""
    entries = sorted(
        ({k: v for k, v in e.items() if k not in VOLATILE} for e in result["per_scenario"]),
        key=lambda e: e["id"],
    )
    keep = ("planner", "mode", "scenarios", "scored", "score", "metrics", "by_type", "failed")
    return {"per_scenario": entries, **{k: result[k] for k in keep}}


@pytest.fixture(scope="module")
def straight_simulate(sim_ds, tmp_path_factory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("sim-straight") / "r.json"
    _run([*SIMULATE, "--data", str(sim_ds), "--out", str(out)])
    return _scores(json.loads(out.read_text()))


def _finished_lines(side: Path) -> int:
    try:
        lines = side.read_bytes().splitlines()
    except FileNotFoundError:
        return 0
    return sum(1 for ln in lines[1:] if ln.startswith(b'{"id"') and ln.endswith(b"}"))


@pytest.mark.parametrize("workers", [1, 2])
def test_simulate_killed_then_rerun_equals_an_uninterrupted_run(sim_ds, straight_simulate, tmp_path, workers):
    assert straight_simulate["scenarios"] == 6 and straight_simulate["failed"] == []
    out = tmp_path / "r.json"
    side = out.with_name(out.name + ".partial.jsonl")
    args = [*SIMULATE, "--data", str(sim_ds), "--out", str(out), "--workers", str(workers)]
    proc = _start(args, tmp_path / "stderr")
    tree = _kill_when(proc, lambda: _finished_lines(side) >= 1, "a finished scenario")
    if workers == 2:
        assert len(tree) >= 3  # the pool's 2 workers and the resource tracker
    assert not _survivors(tree, str(out), GONE_WITHIN_S)
    assert not out.exists() and 1 <= _finished_lines(side) < 6
    _run(args)
    assert _scores(json.loads(out.read_text())) == straight_simulate
    assert not side.exists()


class SegfaultsOnce(LogReplayPlanner):
    """Log replay whose process dies of a SIGSEGV (as in a libsumo crash) at the 3rd step of the
    first scenario it plays, unless ``$CRASHED`` exists (it creates it)."""

    def initialize(self, initialization) -> None:
        super().initialize(initialization)
        self.steps = 0

    def compute_trajectory(self, planner_input):
        self.steps += 1
        mark = Path(os.environ["CRASHED"])
        if self.steps == 3 and not mark.exists():
            mark.touch()
            os.kill(os.getpid(), signal.SIGSEGV)
        return super().compute_trajectory(planner_input)


def test_a_crash_fails_its_scenario_but_a_kill_does_not(sim_ds, tmp_path):
    """One process (--workers 1): a segfault leaves faulthandler's report after the scenario's
    ``started`` line, and the rerun fails that scenario as died; a scenario cut short once by
    ``kill -9`` (no report) is run again, one cut short twice fails."""
    from int2planner.simulation.episode import EpisodeConfig
    from int2planner.simulation.runner import DIED, PlannerSpec, SimulateConfig, _append_line, run_simulation

    ids = Dataset(sim_ds).ids()[:3]
    split = tmp_path / "split.json"
    split.write_text(json.dumps({"scenarios": ids}))
    out = tmp_path / "crash.json"
    args = ["simulate", "--data", str(sim_ds), "--planner", "test_kill_resume:SegfaultsOnce"]
    args += ["--max-steps", "10", "--split", str(split), "--out", str(out), "--quiet"]
    env = {**ENV, "CRASHED": str(tmp_path / "crashed")}
    crashed = subprocess.run([*CLI, *args], env=env, capture_output=True, timeout=600)
    assert crashed.returncode == -signal.SIGSEGV
    r = subprocess.run([*CLI, *args], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(out.read_text())
    assert [(f["id"], f["error"]) for f in result["failed"]] == [(ids[0], DIED)]
    assert sorted(e["id"] for e in result["per_scenario"]) == sorted(ids[1:])

    config = SimulateConfig(
        data=sim_ds,
        planner=PlannerSpec("log_replay"),
        episode=EpisodeConfig(max_steps=10),
        scenario_ids=tuple(ids[:2]),
    )
    out = tmp_path / "killed.json"
    side = out.with_name(out.name + ".partial.jsonl")
    _append_line(side, {"header": config.header()})
    _append_line(side, {"started": ids[0]})  # killed once in ids[0] ...
    _append_line(side, {"started": ids[1]})  # ... and twice in ids[1]
    _append_line(side, {"started": ids[1]})
    result = run_simulation(config, out)
    assert [e["id"] for e in result["per_scenario"]] == [ids[0]]
    assert [(f["id"], f["error"]) for f in result["failed"]] == [(ids[1], DIED)]


# -- DataLoader workers and the parent check ------------------------------------------------------

LOADER = """
import time
from torch.utils.data import IterableDataset
from int2planner.training.data import make_loader

class Stuck(IterableDataset):
    def __iter__(self):
        time.sleep(600)  # a worker busy reading: torch's own parent check never runs
        yield 0

it = iter(make_loader(Stuck(), batch_size=1, num_workers=2))
print("ready", flush=True)
time.sleep(600)
"""


def test_loader_workers_end_with_a_killed_parent(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", LOADER], env=ENV, stdout=subprocess.PIPE)
    assert proc.stdout is not None and proc.stdout.readline() == b"ready\n"
    deadline = time.monotonic() + 60
    while len(_descendants(proc.pid)) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    tree = _kill_when(proc, lambda: True, "")
    assert len(tree) >= 2
    assert not _survivors(tree, "never-in-a-command-line", GONE_WITHIN_S)


@pytest.mark.parametrize(
    ("parent", "alive"),
    [("os.getppid()", True), ("1", True), ("DEAD", False)],
    ids=["the-parent", "another-live-process", "dead-before-the-call"],
)
def test_die_with_parent_checks_the_parent_after_prctl(parent, alive):
    dead = subprocess.Popen(["true"])
    dead.wait()  # reaped: its pid names no process
    code = f"import os; from int2planner.procs import die_with_parent; die_with_parent({parent}); print('on')"
    r = subprocess.run(
        [sys.executable, "-c", code.replace("DEAD", str(dead.pid))], env=ENV, capture_output=True, text=True
    )
    assert (r.returncode, r.stdout) == ((0, "on\n") if alive else (1, "")), r.stderr
