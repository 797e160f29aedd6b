"""``int2planner generate``: SUMO runs -> scenario windows -> a dataset folder.

The work is split into *runs* (one SUMO simulation each, its own seed and, for generated
networks, its own network variant). Each run is one unit of the dataset writer: it lands as one
shard, atomically, so an interrupted ``generate`` resumes by skipping the runs already written.
How many scenarios each run contributes is fixed by the arguments alone, so the content does
not depend on ``--workers``.
"""

from __future__ import annotations

import gzip
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures import TimeoutError as FuturesTimeout
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from queue import Empty as EmptyQueue
from typing import Any

import numpy as np

from int2planner.errors import InputError
from int2planner.procs import die_with_parent
from int2planner.scenario.containers import MapData, Scenario
from int2planner.sources.sumo import demand, network
from int2planner.sources.sumo.recorder import DT, record_run, sumo_options
from int2planner.sources.sumo.windows import (
    CLOSED_LOOP_EGO_TYPES,
    EGO_TYPES,
    WindowBuilder,
    WindowSpec,
    candidate_windows,
    parse_ego_types,
)
from int2planner.store import DatasetWriter

HORIZONS_S = (8, 15)


@dataclass(frozen=True)
class GenerateConfig:
    """Settings of a generated dataset (``workers`` changes speed, never content)."""

    network: str = "grid"
    seed: int = 0
    scenarios: int = 200
    horizon_s: int = 8
    workers: int = 1
    grid_size: int = 5
    warmup_s: float = 90.0
    record_s: float = 120.0
    max_per_run: int = 500
    density_scale: float = 1.0
    ego_types: str | None = None  # e.g. "car,bus,truck"; None: cars (15 s), every vehicle (8 s)
    # > 0: a run stops recording once it has this many candidate windows per scenario of its
    # quota (at most record_s); faster, but the windows come from fewer seconds of traffic.
    # 0 (default): every run records record_s.
    candidates_per_scenario: float = 0.0

    def __post_init__(self) -> None:
        if self.scenarios < 1:
            raise InputError(f"--scenarios {self.scenarios}: must be at least 1")
        if self.horizon_s not in HORIZONS_S:
            raise InputError(f"--horizon-s {self.horizon_s}: must be 8 or 15")
        if self.workers < 1:
            raise InputError(f"--workers {self.workers}: must be at least 1")
        if self.grid_size < 2:
            raise InputError(f"--grid-size {self.grid_size}: must be at least 2")
        looks_like_path = "/" in self.network or ".xml" in self.network or Path(self.network).exists()
        if self.network not in network.NETWORK_KINDS and not looks_like_path:
            raise InputError(
                f"--network {self.network}: unknown network kind, expected one of "
                f"{', '.join(network.NETWORK_KINDS)} or a path to a .net.xml file"
            )
        if self.network_path is not None:
            network.check_network_file(self.network_path)
        if self.warmup_s < 0:
            raise InputError(f"--warmup-s {self.warmup_s}: must be >= 0")
        if self.candidates_per_scenario < 0:
            raise InputError(f"candidates_per_scenario {self.candidates_per_scenario}: must be >= 0")
        min_record = (self.spec.num_steps + 1) * DT
        if self.record_s < min_record:
            raise InputError(f"--record-s {self.record_s}: must be at least {min_record:.1f} s (one window)")

    @property
    def network_path(self) -> Path | None:
        if self.network in network.NETWORK_KINDS:
            return None
        return Path(self.network)

    @property
    def spec(self) -> WindowSpec:
        future = round(self.horizon_s / DT)
        # closed-loop windows start on a 2 s grid, where restart states are saved
        stride = 20 if self.horizon_s == 15 else 10
        closed_loop = self.horizon_s == 15
        if self.ego_types is not None:
            egos = parse_ego_types(self.ego_types)
        else:
            egos = tuple(int(t) for t in (CLOSED_LOOP_EGO_TYPES if closed_loop else EGO_TYPES))
        return WindowSpec(
            future_steps=future, stride_steps=stride, ego_types=egos, collision_free=closed_loop
        )

    def settings(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("workers")
        if d["ego_types"] is None:  # the default: settings as before the option existed
            d.pop("ego_types")
        if not d["candidates_per_scenario"]:  # the default, as before the option existed
            d.pop("candidates_per_scenario")
        if self.network_path is not None:
            d["network"] = str(self.network_path.resolve())
            d["network_sha256"] = network.file_digest(self.network_path)
        return d


@dataclass
class RunResult:
    unit: str
    map: MapData
    net_xml_gz: bytes
    scenarios: list[Scenario]
    splits: list[str]
    stats: dict[str, float] = field(default_factory=dict)


def _map_id(config: GenerateConfig, run: int) -> str:
    if config.network_path is None:
        return f"{config.network}-s{config.seed}-r{run:03d}"
    digest = network.file_digest(config.network_path)[:8]
    name = config.network_path.name.split(".")[0]
    return f"{name}-{digest}"


def run_steps(config: GenerateConfig) -> int:
    """SUMO steps [0.1 s] of one run (warm-up and recording): the unit of the progress bar."""
    return round(config.warmup_s / DT) + round(config.record_s / DT)


# in a pool worker: where run_unit reports its simulation steps (set by _init_worker)
_PROGRESS_QUEUE: Any = None


def _init_worker(parent_pid: int, queue: Any) -> None:
    global _PROGRESS_QUEUE
    die_with_parent(parent_pid)
    _PROGRESS_QUEUE = queue


def run_unit(
    config: GenerateConfig, run: int, quota: int, on_steps: Callable[[int], None] | None = None
) -> RunResult:
    """One SUMO run: network, demand, simulation, and up to ``quota`` scenario windows;
    ``on_steps(n)``: told as SUMO steps are done (in a pool worker, the progress queue is)."""
    if on_steps is None and _PROGRESS_QUEUE is not None:
        on_steps = _PROGRESS_QUEUE.put
    stats: dict[str, float] = {}
    t_start = time.perf_counter()
    run_seed = config.seed * 1000 + run
    with tempfile.TemporaryDirectory(prefix="int2planner-run-") as tmp:
        folder = Path(tmp)
        if config.network_path is None:
            net_path = network.generate_network(
                config.network, run_seed, folder / "net.net.xml", config.grid_size
            )
        else:
            net_path = folder / config.network_path.name
            shutil.copyfile(config.network_path, net_path)
        map_id = _map_id(config, run)
        net = network.read_network(net_path, map_id)
        stats["network_s"] = time.perf_counter() - t_start
        files = demand.write_trips(
            net_path,
            folder,
            run_seed,
            config.warmup_s + config.record_s,
            config.density_scale,
            label=config.network,
        )
        stats["setup_s"] = time.perf_counter() - t_start
        stats["demand_s"] = stats["setup_s"] - stats["network_s"]
        spec = config.spec
        save_steps = None
        if config.horizon_s == 15:
            save_steps = set(range(0, round(config.record_s / DT), spec.stride_steps))
        stop = None
        if config.candidates_per_scenario > 0:
            stop = _enough_candidates(net, spec, config.candidates_per_scenario * quota)
        t_sim = time.perf_counter()
        rec = record_run(
            net_path, files, net, run_seed, config.warmup_s, config.record_s, save_steps, on_steps, stop
        )
        stats["sim_s"] = time.perf_counter() - t_sim
        stats["recorded_s"] = rec.valid.shape[1] * DT
        stats.update(rec.timings)
        stats["agents"] = float(len(rec.ids))
        net_bytes = net_path.read_bytes()
    t_build = time.perf_counter()
    candidates = candidate_windows(rec, net, spec)
    rng = np.random.default_rng([config.seed, run, 3])
    order = rng.permutation(len(candidates))
    run_tag = map_id if config.network_path is None else f"{map_id}-r{run:03d}"
    builder = WindowBuilder(rec, net, spec, source="sumo", run_tag=run_tag)
    scenarios: list[Scenario] = []
    splits: list[str] = []
    for k in order:
        if len(scenarios) >= quota:
            break
        row, start = (int(x) for x in candidates[k])
        s = builder.build(row, start)
        if s is None:
            continue
        scenarios.append(s)
        splits.append(builder.split_of(row))
    stats["build_s"] = time.perf_counter() - t_build
    stats["candidates"] = float(len(candidates))
    return RunResult(
        unit=f"run{run:03d}",
        map=net.map,
        net_xml_gz=gzip.compress(net_bytes, mtime=0),
        scenarios=scenarios,
        splits=splits,
        stats=stats,
    )


def _enough_candidates(net: network.NetworkInfo, spec: WindowSpec, need: float) -> Callable[[Any], bool]:
    """``record_run``'s ``stop``: whether the recording so far has ``need`` candidate windows."""

    def stop(partial: Any) -> bool:
        return len(candidate_windows(partial, net, spec)) >= need

    return stop


def _run_index(unit: str) -> int:
    return int(unit.removeprefix("run"))


def plan_quotas(total: int, max_per_run: int, first_run: int) -> list[tuple[int, int]]:
    """(run index, quota) pairs sharing ``total`` scenarios evenly over the fewest runs."""
    runs = max(1, math.ceil(total / max_per_run))
    base, extra = divmod(total, runs)
    return [(first_run + i, base + (1 if i < extra else 0)) for i in range(runs)]


def generate_dataset(
    config: GenerateConfig, out: Path, overwrite: bool = False, progress: bool = True
) -> dict[str, Any]:
    """Generate (or resume) a dataset in ``out``; returns the final manifest. The progress bar
    counts SUMO seconds simulated over all runs to do (so it moves during a run, with an ETA) and
    shows the scenarios written."""
    from tqdm import tqdm

    settings = config.settings()
    if config.network_path is not None:
        # read the whole network before anything is written: a bad file must leave no dataset
        network.read_network(config.network_path, _map_id(config, 0))  # parsed once: runs reuse it
    fresh = not out.exists()
    writer = DatasetWriter(out, source="sumo", settings=settings, overwrite=overwrite)
    done = {r.unit: r.scenarios for r in writer.shards}
    bar = tqdm(total=0, unit="sim-s", unit_scale=DT, disable=not progress, dynamic_ncols=True)
    written = writer.num_scenarios

    def show(n: int) -> None:
        bar.update(n)

    def scenarios_line() -> None:
        bar.set_postfix_str(f"{written}/{config.scenarios} scenarios", refresh=True)

    scenarios_line()
    next_run = 0
    attempts = 0
    t0 = time.perf_counter()
    pool = queue = None
    if config.workers > 1:
        # spawn: one libsumo per process; workers end with this process (even on kill -9) and
        # report their SUMO steps on a queue that this process reads while it waits
        ctx = get_context("spawn")
        queue = ctx.Queue()
        pool = ProcessPoolExecutor(
            config.workers, mp_context=ctx, initializer=_init_worker, initargs=(os.getpid(), queue)
        )
    try:
        while True:
            # The plan depends on the arguments and on what earlier runs delivered, never on
            # what a resumed dataset already holds, so an interrupted run resumes to the same
            # content: each round shares what the runs before ``next_run`` left missing.
            have = sum(n for unit, n in done.items() if _run_index(unit) < next_run)
            if have >= config.scenarios:
                break
            attempts += 1
            if attempts > 50:
                raise InputError(
                    f"--network {config.network}: gives too few scenario windows "
                    f"({have} of {config.scenarios} after {next_run} runs)"
                )
            plan = plan_quotas(config.scenarios - have, config.max_per_run, next_run)
            next_run = plan[-1][0] + 1
            todo = [(run, quota) for run, quota in plan if f"run{run:03d}" not in done]
            bar.total += len(todo) * run_steps(config)
            bar.refresh()
            if pool is not None:
                futures = [pool.submit(run_unit, config, run, quota) for run, quota in todo]
                results = (_wait(f, queue, show) for f in futures)
            else:
                results = (run_unit(config, run, quota, show) for run, quota in todo)
            for res in results:  # in run order: the shards land in the same order for any --workers
                if res.scenarios:
                    writer.add_map(res.map, {".net.xml.gz": res.net_xml_gz})
                writer.write_shard(res.scenarios, res.splits, res.unit)
                done[res.unit] = len(res.scenarios)
                written += len(res.scenarios)
                scenarios_line()
                del res  # do not hold one run's scenarios while the next one runs
        if queue is not None:  # the reports still in flight
            _drain(queue, show)
    except InputError:
        if fresh:  # bad input found in a run (e.g. no car trips): leave no dataset folder behind
            shutil.rmtree(out, ignore_errors=True)
        raise
    finally:
        bar.close()
        if pool is not None:
            pool.shutdown(cancel_futures=True)
        if queue is not None:
            queue.close()
            queue.cancel_join_thread()
    wall = time.perf_counter() - t0
    return writer.finish(
        extra={
            "sumo": {"version": _sumo_version(), "options": sumo_options(None), "dt": DT},
            "window": asdict(config.spec),
            "generation": {"wall_s": round(wall, 2)},
        }
    )


def _wait(future: Future, queue: Any, show: Callable[[int], None]) -> RunResult:
    """The result of ``future``; meanwhile the workers' step reports on ``queue`` go to ``show``."""
    while True:
        try:
            result = future.result(timeout=0.2)
        except FuturesTimeout:
            result = None
        _drain(queue, show)
        if result is not None:
            return result


def _drain(queue: Any, show: Callable[[int], None]) -> None:
    while True:
        try:
            show(queue.get(timeout=0.05))
        except (EmptyQueue, OSError, ValueError):
            return


def _sumo_version() -> str:
    try:
        from importlib.metadata import version

        return version("eclipse-sumo")
    except Exception:  # pragma: no cover - metadata missing in odd installs
        return "unknown"
