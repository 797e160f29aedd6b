"""Work split over readers and processes: the training stream deals every pass to the
``world x workers`` readers without overlap; the simulation backends (one process, a process
pool, Ray) give the same results; a process that dies in a scenario fails only that scenario;
failed scenarios keep their types and count as 0 everywhere."""

from __future__ import annotations

import os
import signal
import time
from collections import Counter
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from int2planner.features import IntentionPoints
from int2planner.model import get_preset
from int2planner.planners.simple import LogReplayPlanner
from int2planner.store import Dataset, DatasetWriter
from int2planner.training import data as data_mod
from int2planner.training.data import ScenarioStream, StreamPosition, make_loader
from synthetic_scenes import make_scenario

TINY = get_preset("tiny")
PTS = IntentionPoints.default(TINY.features.num_agent_modes, TINY.features.num_ego_intentions)
CONFIGS = [(1, 1), (2, 1), (2, 2), (3, 2)]  # (world size, loader workers per rank)
LAYOUTS = {  # scenarios per shard: fewer shards than readers, more shards, fewer scenarios
    "few_shards": (4, 4, 3),
    "many_shards": (2,) * 8,
    "tiny": (3,),
}


def _write(root: Path, sizes: tuple[int, ...]) -> Path:
    """Shards of ``sizes`` scenarios ``s0, s1, ...``; every third is ``val``, the rest ``train``."""
    w = DatasetWriter(root, source="synthetic", settings={"test": True})
    w.add_map(make_scenario().map)
    n = 0
    for k, size in enumerate(sizes):
        scs = [make_scenario(scenario_id=f"s{n + i}", seed=n + i) for i in range(size)]
        w.write_shard(scs, ["val" if (n + i) % 3 == 2 else "train" for i in range(size)], unit=f"u{k}")
        n += size
    w.finish()
    return root


@pytest.fixture(scope="module")
def layouts(tmp_path_factory) -> dict[str, Path]:
    return {name: _write(tmp_path_factory.mktemp(name) / "ds", s) for name, s in LAYOUTS.items()}


def _key(x: float) -> float:
    return round(float(x), 5)


def _origins(root: Path, split: str) -> tuple[dict[float, str], list[list[float]]]:
    """Ego origin x -> scenario id over the split, and per shard the origins of its scenarios of
    the split in storage order (what :meth:`ScenarioStream.deal` indexes)."""
    ds, stream = Dataset(root), ScenarioStream(root, split, TINY.features, PTS, infinite=False)
    from int2planner.features import FeatureBuilder

    builder = FeatureBuilder(TINY.features, PTS)
    by_origin: dict[float, str] = {}
    per_shard: list[list[float]] = []
    for k in range(len(stream.shard_counts)):
        row = []
        for sc in ds.iter_shard(k, split):
            x = _key(builder.build_sample(sc)[0].origin[0])
            by_origin[x] = sc.scenario_id
            row.append(x)
        per_shard.append(row)
    assert len(by_origin) == sum(stream.shard_counts)  # the origin identifies the scenario
    return by_origin, per_shard


def _reader_samples(monkeypatch, stream: ScenarioStream, rank: int, world: int, worker: int, workers: int):
    """The real ``__iter__`` of ``stream`` as loader ``worker`` of ``workers`` on ``rank``."""
    monkeypatch.setattr(data_mod, "_rank_world", lambda: (rank, world))
    info = SimpleNamespace(id=worker, num_workers=workers)
    monkeypatch.setattr(data_mod, "get_worker_info", lambda: info)
    return iter(stream)


@pytest.mark.parametrize("layout", list(LAYOUTS))
@pytest.mark.parametrize(("world", "workers"), CONFIGS)
@pytest.mark.parametrize("split", ["train", "val"])
def test_finite_pass_reads_every_scenario_exactly_once_over_all_readers(
    monkeypatch, layouts, layout, world, workers, split
):
    root = layouts[layout]
    by_origin, _ = _origins(root, split)
    stream = ScenarioStream(root, split, TINY.features, PTS, infinite=False)
    seen: list[str] = []
    per_rank = []
    for rank in range(world):
        n = 0
        for w in range(workers):
            for feats, _ in _reader_samples(monkeypatch, stream, rank, world, w, workers):
                seen.append(by_origin[_key(feats.origin[0])])
                n += 1
        per_rank.append(n)
    assert sorted(seen) == sorted(by_origin.values()), Counter(seen)
    assert max(per_rank) - min(per_rank) <= 1  # ranks are balanced to one scenario


def _passes(stream: ScenarioStream, readers: int, passes: int) -> list[list[tuple[int, int]]]:
    """Per pass < ``passes``: the (shard, index) dealt to all readers together."""
    out: list[list[tuple[int, int]]] = [[] for _ in range(passes)]
    for r in range(readers):
        n = 0
        for e, k, i in stream.deal(r, readers):
            if e >= passes:
                break
            out[e].append((k, i))
            n += 1
        assert n > 0  # every reader has data, even with fewer scenarios than readers
    return out


@pytest.mark.parametrize("layout", list(LAYOUTS))
@pytest.mark.parametrize(("world", "workers"), CONFIGS)
def test_training_passes_are_dealt_without_overlap(layouts, layout, world, workers):
    stream = ScenarioStream(layouts[layout], "train", TINY.features, PTS, infinite=True, seed=7)
    everything = sorted((k, i) for k, c in enumerate(stream.shard_counts) for i in range(c))
    passes = _passes(stream, world * workers, 3)
    for e, dealt in enumerate(passes):
        assert sorted(dealt) == everything, (e, Counter(dealt))


def test_iter_yields_what_the_deal_says(monkeypatch, layouts):
    """Rank 1 of 3, worker 1 of 2: its samples are its deal's scenarios, in order, across passes."""
    root = layouts["few_shards"]
    _, per_shard = _origins(root, "train")
    stream = ScenarioStream(root, "train", TINY.features, PTS, infinite=True, seed=2)
    want = []
    for _, k, i in stream.deal(1 * 2 + 1, 6):
        want.append(per_shard[k][i])
        if len(want) == 7:  # 8 scenarios, 6 readers: blocks of 2, from passes 0 to 5
            break
    got = []
    for feats, _ in _reader_samples(monkeypatch, stream, 1, 3, 1, 2):
        got.append(_key(feats.origin[0]))
        if len(got) == 7:
            break
    assert got == want


def test_resume_on_every_rank_continues_the_same_batches(monkeypatch, layouts):
    """2 ranks x 2 workers: after S consumed batches each rank continues with batch S of the
    uninterrupted run (the DataLoader takes batch j from worker j % workers)."""
    root = layouts["many_shards"]

    def batches(rank: int, consumed: int, n: int) -> list[list[float]]:
        """The first ``n`` batches of this rank, interleaved over its 2 workers as a loader does."""
        stream = ScenarioStream(
            root, "train", TINY.features, PTS, infinite=True, seed=1, batch_size=2,
            position=StreamPosition(consumed),
        )  # fmt: skip
        per_worker = []
        for w in range(2):
            it = _reader_samples(monkeypatch, stream, rank, 2, w, 2)
            xs = [_key(next(it)[0].origin[0]) for _ in range(2 * n)]  # n batches of 2
            per_worker.append([xs[j : j + 2] for j in range(0, 2 * n, 2)])
        return [per_worker[j % 2][j // 2] for j in range(n)]

    for rank in range(2):
        full = batches(rank, 0, 10)  # 11 scenarios, 4 readers: blocks of 3, over several passes
        assert batches(rank, 3, 7) == full[3:]
        assert batches(rank, 4, 6) == full[4:]


def test_real_loader_workers_split_the_validation_pass(layouts):
    root = layouts["many_shards"]
    by_origin, _ = _origins(root, "val")
    stream = ScenarioStream(root, "val", TINY.features, PTS, infinite=False)
    seen = [by_origin[_key(x)] for b in make_loader(stream, 2, num_workers=2) for x in b.origin[:, 0]]
    assert sorted(seen) == sorted(by_origin.values())


def test_a_split_with_no_scenarios_yields_nothing(layouts):
    stream = ScenarioStream(layouts["tiny"], "test", TINY.features, PTS, infinite=True)
    assert list(stream) == [] and list(stream.deal(0, 4)) == []
    assert np.sum(stream.shard_counts) == 0


# -- simulation backends ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sim_ds(tmp_path_factory) -> Path:
    """3 closed-loop scenarios of a small SUMO grid (15 s windows)."""
    from int2planner.cli import main

    out = tmp_path_factory.mktemp("sim") / "ds"
    args = ["generate", "--out", str(out), "--network", "grid", "--seed", "4", "--scenarios", "3"]
    args += ["--horizon-s", "15", "--grid-size", "3", "--warmup-s", "40", "--record-s", "60", "--quiet"]
    assert main(args) == 0
    return out


def _comparable(result: dict) -> dict:
    """Per scenario id: everything but the wall-clock timings."""
    out = {}
    for e in result["per_scenario"]:
        out[e["id"]] = {k: v for k, v in e.items() if k not in ("timing", "wall_s")}
    return dict(sorted(out.items()))


class ThreadsProbe(LogReplayPlanner):
    """Fails every scenario with the torch thread count of the process that simulates it."""

    def initialize(self, initialization) -> None:
        import torch

        raise RuntimeError(f"torch threads {torch.get_num_threads()}")


def _with_tests_on_path(monkeypatch) -> None:
    """Ray workers import ``test_distributed`` planners through PYTHONPATH (a pool's processes
    get this process's sys.path)."""
    tests = str(Path(__file__).parent)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([tests, os.environ.get("PYTHONPATH", "")]))


@pytest.mark.sumo
def test_one_process_a_pool_and_ray_give_identical_results(sim_ds, tmp_path, monkeypatch):
    """The same scenarios give the same entries, bit for bit, in every backend, and every
    simulation process runs with the run's torch thread count (learned plans depend on it),
    not with this process's."""
    ray = pytest.importorskip("ray")
    import torch

    from int2planner.simulation.episode import EpisodeConfig
    from int2planner.simulation.runner import PlannerSpec, SimulateConfig, run_simulation

    _with_tests_on_path(monkeypatch)
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    ids = tuple(sorted(Dataset(sim_ds).ids())[:2])
    backends = (("one", 1, None), ("pool", 2, None), ("ray", 2, "local"))
    results: dict[tuple[str, str], dict] = {}
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        for planner, scenarios in (("idm", ids), ("test_distributed:ThreadsProbe", ids[:1])):
            for name, workers, address in backends:
                config = SimulateConfig(
                    data=sim_ds,
                    planner=PlannerSpec(planner),
                    episode=EpisodeConfig(max_steps=40, step_budget_s=60.0),  # no timing failures
                    workers=workers,
                    ray_address=address,
                    scenario_ids=scenarios,
                )
                results[planner, name] = run_simulation(config, tmp_path / f"{name}{len(results)}.json")
        assert torch.get_num_threads() == 2  # the one-process run gave this process's setting back
    finally:
        ray.shutdown()
        torch.set_num_threads(before)
    one = _comparable(results["idm", "one"])
    assert list(one) == list(ids) and all(e["steps"] == 40 for e in one.values())
    for name in ("pool", "ray"):
        r, ref = results["idm", name], results["idm", "one"]
        assert _comparable(r) == one, name  # bit for bit: scores, metrics, details
        assert (r["score"], r["metrics"], r["by_type"]) == (ref["score"], ref["metrics"], ref["by_type"])
    for name, _, _ in backends:
        (f,) = results["test_distributed:ThreadsProbe", name]["failed"]
        assert f["error"] == "planner: initialize: RuntimeError: torch threads 1", name


def _start_x(init) -> str:
    """The ego's first logged x [m] of an oracle initialization: tells the scenarios apart."""
    return f"{float(init.expert_states[0, 0]):.3f}"


class DiesInOneScenario(LogReplayPlanner):
    """Log replay that marks every scenario it starts (``<start x>.<pid>`` in ``$MARKS``). In the
    scenario whose ego starts at x = ``$DIE_AT_X`` its process dies of a SIGSEGV (as in a libsumo
    crash) at the 5th step, once another scenario has started; the others hold at their 5th step
    until 2 s after that death, so that they are in flight when it happens."""

    def initialize(self, initialization) -> None:
        super().initialize(initialization)
        self.x, self.steps = _start_x(initialization), 0
        (Path(os.environ["MARKS"]) / f"{self.x}.{os.getpid()}").touch()

    def compute_trajectory(self, planner_input):
        self.steps += 1
        if self.steps == 5:
            died = Path(os.environ["MARKS"]) / "died"
            if self.x == os.environ["DIE_AT_X"]:
                _wait_for(lambda: bool(set(_marks()) - {self.x}))
                died.touch()
                os.kill(os.getpid(), signal.SIGSEGV)
            _wait_for(died.exists)
            time.sleep(max(0.0, died.stat().st_mtime + 2.0 - time.time()))
        return super().compute_trajectory(planner_input)


def _wait_for(condition, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.01)


def _marks() -> Counter:
    """How many times each scenario (by start x) was started."""
    names = [p.name for p in Path(os.environ["MARKS"]).iterdir()]
    return Counter(n.rsplit(".", 1)[0] for n in names if n != "died")


@pytest.mark.sumo
@pytest.mark.parametrize("backend", ["pool", "ray"])
def test_a_process_that_dies_fails_only_its_scenario(sim_ds, tmp_path, monkeypatch, backend):
    from int2planner.planners.base import initialization_for
    from int2planner.simulation.episode import EpisodeConfig
    from int2planner.simulation.runner import DIED, PlannerSpec, SimulateConfig, run_simulation

    if backend == "ray":
        pytest.importorskip("ray")
    ds = Dataset(sim_ds)
    ids = ds.ids()  # the order they are started in
    starts = [_start_x(initialization_for(LogReplayPlanner(), ds.get(i))) for i in ids]
    assert len(set(starts)) == len(ids) == 3
    (tmp_path / "marks").mkdir()
    monkeypatch.setenv("MARKS", str(tmp_path / "marks"))  # the workers inherit the environment
    monkeypatch.setenv("DIE_AT_X", starts[0])  # in flight together with ids[1] (2 workers)
    _with_tests_on_path(monkeypatch)
    config = SimulateConfig(
        data=sim_ds,
        planner=PlannerSpec("test_distributed:DiesInOneScenario"),
        episode=EpisodeConfig(max_steps=20, step_budget_s=60.0),  # the 2 s hold is no failure
        workers=2,
        ray_address="local" if backend == "ray" else None,
        scenario_ids=tuple(ids),
    )
    r = run_simulation(config, tmp_path / "r.json")
    assert r["failed"] == [{"id": ids[0], "types": list(ds.get(ids[0]).types), "error": DIED}]
    assert sorted(e["id"] for e in r["per_scenario"]) == sorted(ids[1:])
    assert all(e["steps"] == 20 for e in r["per_scenario"])
    assert r["scenarios"] == 3 and r["scored"] == 2
    assert r["score"] == pytest.approx(sum(e["score"] for e in r["per_scenario"]) / 3)
    marks = _marks()
    if backend == "ray":  # Ray loses only the dead worker's task, and does not retry it
        assert marks == Counter(starts)
    else:  # the dead one ran again alone; ids[1] too if it was still in flight when the pool
        # noticed (CPython may notice a dead worker only at the pool's next event, ids[1]'s end)
        assert marks[starts[0]] == 2 and marks[starts[1]] in (1, 2) and marks[starts[2]] == 1, marks


# -- failures in the result JSON (hand-built entries) ---------------------------------------------


def _entry(sid: str, types: list[str], score: float) -> dict:
    from int2planner.metrics.closed_loop import MetricName

    return {"id": sid, "types": types, "score": score, **{str(m): score for m in MetricName}, "steps": 10}


def test_failed_scenarios_keep_their_types_and_count_as_zero_in_every_mean():
    from int2planner.metrics.closed_loop import MetricName
    from int2planner.simulation.runner import DIED, PlannerSpec, SimulateConfig, _aggregate

    config = SimulateConfig(data=Path("ds"), planner=PlannerSpec("idm"))
    entries = [
        _entry("a", ["starting_left_turn"], 1.0),
        _entry("b", ["starting_left_turn", "high_magnitude_speed"], 0.5),
        {"id": "c", "types": [], "error": "planner: boom"},  # failed before the scenario was read
        {"id": "d", "error": DIED},  # as the sidecar of a died run gives it
    ]
    types_of = {"a": ("starting_left_turn",), "c": ("high_magnitude_speed",), "d": ("starting_left_turn",)}
    r = _aggregate(config, entries, wall_s=1.0, steps_this_run=20, types_of=types_of)
    assert r["failed"] == [
        {"id": "c", "types": ["high_magnitude_speed"], "error": "planner: boom"},
        {"id": "d", "types": ["starting_left_turn"], "error": DIED},
    ]
    assert r["scenarios"] == 4 and r["scored"] == 2
    assert r["score"] == pytest.approx(1.5 / 4)
    assert r["metrics"] == {str(m): pytest.approx(1.5 / 4) for m in MetricName}  # as the score
    left, fast = r["by_type"]["starting_left_turn"], r["by_type"]["high_magnitude_speed"]
    assert (left["scenarios"], left["scored"], fast["scenarios"], fast["scored"]) == (3, 2, 2, 1)
    assert left["score"] == pytest.approx(1.5 / 3) and fast["score"] == pytest.approx(0.25)
    assert fast["metrics"]["ego_progress"] == pytest.approx(0.25)
    assert set(r["by_type"]) == {"starting_left_turn", "high_magnitude_speed"}
    empty = _aggregate(config, [], wall_s=0.0, steps_this_run=0)
    assert empty["score"] == 0.0 and empty["scored"] == 0 and empty["by_type"] == {}


def test_hard_split_ranks_failed_scenarios_as_zero_under_their_types():
    from int2planner.simulation.splits import hard_split

    result = {
        "per_scenario": [
            {"id": "a", "types": ["starting_left_turn"], "score": 0.9},
            {"id": "b", "types": ["starting_left_turn"], "score": 0.2},
            {"id": "c", "types": ["starting_left_turn", "high_magnitude_speed"], "score": 0.6},
        ],
        "failed": [
            {"id": "d", "types": ["starting_left_turn"], "error": "x"},
            {"id": "e", "error": "x"},  # an older result: no types, found in the dataset
        ],
    }
    split = hard_split(result, per_type=2, types_of={"e": ("high_magnitude_speed",)})
    assert split == {"starting_left_turn": ["d", "b"], "high_magnitude_speed": ["e", "c"]}
    assert hard_split(result, per_type=2) == {"starting_left_turn": ["d", "b"], "high_magnitude_speed": ["c"]}
