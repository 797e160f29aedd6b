"""``int2planner simulate``: closed-loop episodes over a dataset, in parallel, resumable.

Each scenario is one unit of work. Workers are processes (spawn context: one libsumo per process)
or Ray tasks (``ray_address``); each builds its planner once and reads scenarios and networks
from the dataset folder itself (with Ray, the folder must be reachable from every node). Every
finished scenario (scored or failed) is appended as one JSON line to ``OUT.partial.jsonl`` next
to the output; a rerun with the same settings skips the scenarios listed there. The final JSON
(DESIGN §9) is written atomically and the sidecar removed.

The backends give identical results (same entries, bit for bit): every simulation process, this
one included when ``workers == 1``, runs torch with ``SimulateConfig.threads`` intra-op threads
(default 1; a learned planner's plans change in the last bits with the thread count).

A process that dies in a scenario (libsumo can segfault, which no exception handler sees) fails
that scenario with :data:`DIED` and the run goes on, whatever the backend:

- one worker: the scenario runs in this process; a ``started`` line in the sidecar marks it, and
  a crash (SIGSEGV, SIGABRT... ) appends faulthandler's report to the sidecar. The resumed run
  records a crashed scenario as died instead of crashing on it again; one that was merely cut
  short (``kill -9``, no report) is run again, and fails as died only if it was cut short twice
  (the OOM killer would cut it short every time);
- a process pool: at most ``workers`` scenarios are in flight; when a worker dies the pool breaks
  and every in-flight scenario is a suspect. Each suspect is run again alone in a fresh one-worker
  pool (the one that dies again is failed, the others are scored), then a fresh pool goes on;
- Ray: the dead worker's task raises ``WorkerCrashedError``; only that scenario fails.

Failed scenarios (died, planner or SUMO errors) are listed under ``failed`` with their types and
count as 0: in ``score``, in each of the eight ``metrics`` means and in ``by_type``, so every
mean is over all ``scenarios`` and ``metrics`` stays consistent with ``score``. ``scored`` counts
the scenarios that were not failed.

With ``episodes_dir`` (``--save-episodes DIR``) the worker that scores a scenario also writes its
episode (:func:`~int2planner.simulation.recording.save_episode`: poses, plans, agents, lights, the
map around the ego, the first failing frame of each failed metric) to
``DIR/<planner>_<mode>/<scenario>.npz``, atomically; the JSON then has
``settings.episodes_dir`` and ``episodes`` (scenario id -> file), paths relative to the JSON's
folder where they are inside it (:func:`episode_files` resolves them). The entries are the same
with or without it.
"""

from __future__ import annotations

import faulthandler
import json
import os
import sys
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from int2planner.errors import InputError
from int2planner.metrics.closed_loop import MetricName
from int2planner.planners.base import Planner
from int2planner.procs import die_with_parent
from int2planner.simulation.episode import EpisodeConfig, PlannerError, run_episode, score_result
from int2planner.simulation.recording import episode_file_name, safe_name, save_episode
from int2planner.simulation.world import Mode, SumoError


@dataclass(frozen=True)
class PlannerSpec:
    """How a worker builds the planner: a built-in name or ``package.module:Class``
    (:func:`~int2planner.planners.registry.make_planner`, the same path as ``evaluate``)."""

    name: str
    checkpoint: str | None = None
    runtime: str = "torch"  # or "onnx": int2planner's network through onnxruntime
    onnx: str | None = None  # the exported file (default: the cached export of the checkpoint)
    options: tuple[tuple[str, str], ...] = ()  # ``--planner-option KEY=VALUE``: config fields set

    def build(self) -> Planner:
        from int2planner.planners.registry import make_planner

        return make_planner(
            self.name,
            checkpoint=self.checkpoint,
            runtime=self.runtime,
            onnx=self.onnx,
            options=dict(self.options) or None,
        )


@dataclass(frozen=True)
class SimulateConfig:
    """Settings of a ``simulate`` run (``workers`` and ``ray_address`` change speed, not results).

    ``threads``: torch / OpenMP intra-op threads of every simulation process, whatever the
    backend (a learned planner's plans change in the last bits with the thread count, so it is
    a setting of the results, not of the speed).
    """

    data: Path
    planner: PlannerSpec
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    workers: int = 1
    ray_address: str | None = None
    scenario_ids: tuple[str, ...] | None = None  # default: every scenario of the dataset
    threads: int = 1
    # --save-episodes: each scenario's episode is written to episodes_dir/<planner>_<mode>/
    # (:func:`episodes_folder`); not a setting of the results (not in the resume header)
    episodes_dir: Path | None = None

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise InputError(f"--workers {self.workers}: must be at least 1")
        if self.threads < 1:
            raise InputError(f"--threads {self.threads}: must be at least 1")

    def header(self) -> dict[str, Any]:
        """What must match for a sidecar to be resumed."""
        return {
            "data": str(Path(self.data).resolve()),
            "planner": self.planner.name,
            "checkpoint": self.planner.checkpoint,
            "mode": str(self.episode.mode),
            "max_steps": self.episode.max_steps,
            "step_budget_s": self.episode.step_budget_s,
            "budget_clock": self.episode.budget_clock,
            "threads": self.threads,
            # plans differ in the last bits between runtimes; torch runs keep their old header
            **({"runtime": self.planner.runtime} if self.planner.runtime != "torch" else {}),
            # planner settings changed from their defaults; runs without keep their old header
            **({"planner_options": dict(self.planner.options)} if self.planner.options else {}),
        }


# -- one scenario (runs in a worker) --------------------------------------------------------------

_STATE: dict[str, Any] = {}

DIED = "the simulation process died in this scenario (a SUMO crash?)"
CRASH_REPORT = b"Fatal Python error"  # how faulthandler's report of a fatal signal begins


def _limit_threads(threads: int) -> None:
    """Worker initializer: ``threads`` intra-op threads for torch (and OpenMP), the same in
    every backend (:class:`SimulateConfig`)."""
    os.environ["OMP_NUM_THREADS"] = str(threads)
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(threads)


def _init_worker(threads: int, parent_pid: int) -> None:
    """Pool worker initializer: end with the parent (:func:`~int2planner.procs.die_with_parent`,
    so that ``kill -9`` of ``simulate`` leaves no worker behind), then :func:`_limit_threads`."""
    die_with_parent(parent_pid)
    _limit_threads(threads)


def _torch_threads() -> int | None:
    try:
        import torch
    except ImportError:
        return None
    return torch.get_num_threads()


@contextmanager
def _threads_here(threads: int) -> Iterator[None]:
    """:func:`_limit_threads` in this process for a ``with`` block, then the previous setting."""
    env, before = os.environ.get("OMP_NUM_THREADS"), _torch_threads()
    _limit_threads(threads)
    try:
        yield
    finally:
        if before is not None:
            _limit_threads(before)
        if env is None:
            os.environ.pop("OMP_NUM_THREADS", None)
        else:
            os.environ["OMP_NUM_THREADS"] = env


def _simulate_ray(
    threads: int,
    data: str,
    scenario_id: str,
    spec: PlannerSpec,
    episode: EpisodeConfig,
    episodes: str | None = None,
) -> dict[str, Any]:
    """:func:`simulate_one` in a Ray worker, with the run's thread count."""
    _limit_threads(threads)
    return simulate_one(data, scenario_id, spec, episode, episodes)


def _worker_state(data: str, spec: PlannerSpec) -> tuple[Any, Planner]:
    from int2planner.store import Dataset

    key = (data, spec)
    if _STATE.get("key") != key:
        _STATE.clear()
        _STATE["key"] = key
        _STATE["ds"] = Dataset(data)
        _STATE["planner"] = spec.build()
    return _STATE["ds"], _STATE["planner"]


def simulate_one(
    data: str, scenario_id: str, spec: PlannerSpec, episode: EpisodeConfig, episodes: str | None = None
) -> dict[str, Any]:
    """The result entry of one scenario; failures are returned as ``{"id", "error"}``. With
    ``episodes`` (a folder), the scored episode is also saved there
    (:func:`~int2planner.simulation.recording.save_episode`, file :func:`episode_file_name`); the
    entry is the same, unless writing the file failed (``episode_error``)."""
    t0 = time.perf_counter()
    types: list[str] = []
    try:
        ds, planner = _worker_state(data, spec)
        scenario = ds.get(scenario_id)
        types = list(scenario.types)
        net = ds.map_file(scenario.map.map_id, ".net.xml.gz")
        if not net.exists():
            raise SumoError(f"no SUMO network stored for map {scenario.map.map_id}")
        result = run_episode(scenario, net, planner, episode, record_plans=episodes is not None)
        entry = {"id": scenario_id, "types": types, **score_result(result)}
        if episodes is not None:
            path = Path(episodes) / episode_file_name(scenario_id)
            error = _save(path, scenario, result, entry, data, spec, episode)
            if error is not None:
                entry["episode_error"] = error
    except PlannerError as e:
        return {"id": scenario_id, "types": types, "error": f"planner: {e}"}
    except SumoError as e:
        return {"id": scenario_id, "types": types, "error": f"sumo: {e}"}
    except Exception as e:  # a bug or bad data: the run goes on, the scenario scores 0
        tb = traceback.format_exc(limit=3).strip().splitlines()[-1]
        return {"id": scenario_id, "types": types, "error": f"internal: {type(e).__name__}: {e} ({tb})"}
    entry["wall_s"] = round(time.perf_counter() - t0, 4)
    return entry


def _save(
    path: Path,
    scenario: Any,
    result: Any,
    entry: dict[str, Any],
    data: str,
    spec: PlannerSpec,
    episode: EpisodeConfig,
) -> str | None:
    """Save the episode; a write that fails (disk full...) is returned, not raised: the scenario
    stays scored."""
    meta = {"dataset": data, "planner": spec.name, "checkpoint": spec.checkpoint, "mode": str(episode.mode)}
    try:
        save_episode(path, scenario, result, entry, **meta)
    except OSError as e:
        return f"{path}: {e.strerror or e}"
    return None


def episodes_folder(root: Path, planner: str, mode: str | Mode) -> Path:
    """Where ``simulate --save-episodes ROOT`` writes the episodes of a run:
    ``ROOT/<planner>_<mode>`` (the planner's name made file-safe)."""
    return Path(root) / f"{safe_name(planner)}_{mode}"


def _relative(path: Path, base: Path) -> str:
    """``path`` relative to ``base`` where it is inside it, else absolute."""
    path, base = path.resolve(), base.resolve()
    try:
        return str(path.relative_to(base))
    except ValueError:
        return str(path)


def episode_files(result: dict[str, Any], result_path: Path) -> dict[str, Path]:
    """Scenario id -> saved episode file of a ``simulate`` result JSON (``result``, read from
    ``result_path``): its ``episodes`` field, paths relative to the JSON's folder resolved; {}
    for a run without ``--save-episodes``. Only files that exist are listed."""
    base = Path(result_path).parent
    out = {}
    for sid, rel in (result.get("episodes") or {}).items():
        p = Path(rel)
        p = p if p.is_absolute() else base / p
        if p.is_file():
            out[str(sid)] = p
    return out


# -- sidecar --------------------------------------------------------------------------------------


def sidecar_path(out: Path) -> Path:
    return out.with_name(out.name + ".partial.jsonl")


def _append_line(path: Path, record: dict[str, Any]) -> None:
    """Append one JSON line with a single write (O_APPEND) and fsync."""
    data = (json.dumps(record, allow_nan=False) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)


def read_sidecar(path: Path, header: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Finished entries by id; a torn last line (killed writer) is ignored. A scenario started
    and never finished is failed as :data:`DIED` if a crash report follows its ``started`` line
    or if it was started twice; else (cut short once, e.g. ``kill -9``) it is left to be run."""
    if not path.exists():
        return {}
    done: dict[str, dict[str, Any]] = {}
    starts: Counter[str] = Counter()
    crashed: set[str] = set()
    current: str | None = None  # the scenario in flight at this point of the file
    lines = path.read_bytes().splitlines()
    for k, line in enumerate(lines):
        if line.startswith(CRASH_REPORT):
            if current is not None:
                crashed.add(current)
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if k == 0:
            if rec.get("header") != header:
                raise InputError(f"{path}: left by a run with other settings; delete it to start over")
            continue
        if not isinstance(rec, dict):
            continue
        current = None
        if "started" in rec:
            starts[rec["started"]] += 1
            current = rec["started"]
        elif "aborted" in rec:  # interrupted (ctrl-c): to be redone
            starts[rec["aborted"]] -= 1
        elif "id" in rec:
            done[rec["id"]] = rec
    # crashed (libsumo can segfault, which no exception handler sees) or cut short twice: it fails
    # instead of crashing every resumed run again
    for sid in sorted(sid for sid, n in starts.items() if n > 0 and sid not in done):
        if sid in crashed or starts[sid] >= 2:
            done[sid] = {"id": sid, "error": DIED}
    return done


@contextmanager
def _crash_reports(path: Path) -> Iterator[None]:
    """faulthandler writes its report of a fatal signal (SIGSEGV, SIGABRT, ...) to ``path`` for a
    ``with`` block (:func:`read_sidecar` tells a crash from ``kill -9`` by it)."""
    was_enabled = faulthandler.is_enabled()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    faulthandler.enable(file=fd, all_threads=False)
    try:
        yield
    finally:
        faulthandler.disable()
        os.close(fd)
        if was_enabled and sys.__stderr__ is not None:
            faulthandler.enable(file=sys.__stderr__)


def _end_line(path: Path) -> None:
    """Finish a last line left without its newline (a torn record or a crash report), so that
    the next record appended is a line of its own."""
    with path.open("rb") as f:
        f.seek(0, os.SEEK_END)
        if f.tell() == 0:
            return
        f.seek(-1, os.SEEK_END)
        torn = f.read(1) != b"\n"
    if torn:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND)
        try:
            os.write(fd, b"\n")
        finally:
            os.close(fd)


# -- the run --------------------------------------------------------------------------------------


def _summary(entries: list[dict[str, Any]]) -> dict[str, Any]:
    """``scenarios``, ``scored``, ``score`` and the eight ``metrics`` means of ``entries``; a
    failed entry counts as 0 in every mean (no entries: score 0, metrics None)."""
    n = len(entries)
    ok = [e for e in entries if "error" not in e]

    def mean(key: str) -> float | None:
        return float(sum(float(e[key]) for e in ok) / n) if n else None

    return {
        "scenarios": n,
        "scored": len(ok),
        "score": mean("score") if n else 0.0,
        "metrics": {str(m): mean(str(m)) for m in MetricName},
    }


def _aggregate(
    config: SimulateConfig,
    entries: list[dict[str, Any]],
    wall_s: float,
    steps_this_run: int,
    types_of: dict[str, tuple[str, ...]] | None = None,
) -> dict[str, Any]:
    """The result JSON. Failed entries keep their types (from ``types_of``, the dataset's id ->
    types, where given: a scenario that failed before it was read has none of its own) and count
    as 0 in every mean (module docstring); ``by_type`` counts a scenario under each of its types.
    ``steps_per_s`` counts only the steps simulated in this invocation (a resumed run's earlier
    scenarios are not in ``wall_s``)."""
    types_of = types_of or {}
    entries = [
        {**e, "types": list(types_of.get(e["id"], e.get("types", ())))}
        if "error" in e or "types" not in e
        else e
        for e in entries
    ]
    ok = [e for e in entries if "error" not in e]
    failed = [{"id": e["id"], "types": e["types"], "error": e["error"]} for e in entries if "error" in e]
    by_type = {
        t: _summary([e for e in entries if t in e["types"]])
        for t in sorted({t for e in entries for t in e["types"]})
    }
    timing: dict[str, float] = {}
    for e in ok:
        for k, v in e.get("timing", {}).items():
            timing[k] = timing.get(k, 0.0) + v
    total = sum(timing.values())
    return {
        "planner": config.planner.name,
        "mode": str(config.episode.mode),
        **_summary(entries),
        "by_type": by_type,
        "per_scenario": ok,
        "failed": failed,
        "wall_s": round(wall_s, 3),
        "steps_per_s": round(steps_this_run / wall_s, 2) if wall_s > 0 else None,
        "time_share": {k: round(v / total, 4) for k, v in timing.items()} if total > 0 else {},
        "settings": {**config.header(), "workers": config.workers, "ray": config.ray_address},
    }


def _atomic_write_json(path: Path, obj: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, allow_nan=False))
    os.replace(tmp, path)


def check_simulable(ds: Any, ids: list[str]) -> None:
    """Raise :class:`InputError` (before any episode starts) if ``ds`` cannot be simulated closed
    loop: no scenarios, 8 s windows, no SUMO restart state, or no stored SUMO network."""
    if not ids:
        raise InputError(f"--data {ds.root}: no scenarios to simulate")
    horizon = ds.manifest.get("settings", {}).get("horizon_s")
    if horizon is not None and float(horizon) < 15:
        raise InputError(
            f"--data {ds.root}: {horizon} s scenarios; closed loop needs 15 s ones "
            "(int2planner generate --horizon-s 15)"
        )
    first = ds.get(ids[0])
    if first.restart is None:
        raise InputError(
            f"--data {ds.root}: scenario {ids[0]} has no SUMO state to restart from "
            "(closed loop runs on SUMO datasets made with --horizon-s 15)"
        )
    if not ds.map_file(first.map.map_id, ".net.xml.gz").is_file():
        raise InputError(f"--data {ds.root}: no SUMO network stored for map {first.map.map_id}")


class _ProgressBar:
    """Scenarios done (with ETA) and the running closed-loop score (failed scenarios count 0, as
    in the result); a failed scenario's error is printed above the bar."""

    def __init__(self, ids: list[str], done: dict[str, dict[str, Any]], name: str, enabled: bool):
        from tqdm import tqdm

        self.wanted = set(ids)
        self.scores = [_entry_score(e) for i, e in done.items() if i in self.wanted]
        self.failed = sum(1 for i, e in done.items() if i in self.wanted and "error" in e)
        self.bar = tqdm(
            total=len(ids),
            initial=len(self.scores),
            unit="scn",
            desc=name,
            disable=not enabled,
            dynamic_ncols=True,
        )
        self._postfix()

    def _postfix(self) -> None:
        if self.scores:
            mean = sum(self.scores) / len(self.scores)
            self.bar.set_postfix_str(f"score {mean:.3f}, {self.failed} failed", refresh=False)

    def add(self, entry: dict[str, Any]) -> None:
        if entry["id"] not in self.wanted:
            return
        self.scores.append(_entry_score(entry))
        if "error" in entry:
            self.failed += 1
            if not self.bar.disable:
                self.bar.write(f"{entry['id']}: failed: {entry['error']}", file=sys.stderr)
        self._postfix()
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def _entry_score(entry: dict[str, Any]) -> float:
    return 0.0 if "error" in entry else float(entry.get("score", 0.0))


def run_simulation(config: SimulateConfig, out: Path, progress: bool = False) -> dict[str, Any]:
    """Simulate every scenario (resuming from ``out``'s sidecar), write and return the JSON."""
    from int2planner.store import Dataset

    out = Path(out)
    ds = Dataset(config.data)
    all_ids = ds.ids()
    ids = list(config.scenario_ids) if config.scenario_ids is not None else all_ids
    unknown = sorted(set(ids) - set(all_ids))
    if unknown:
        raise InputError(f"--split: {len(unknown)} scenario id(s) not in {config.data}, e.g. {unknown[0]}")
    check_simulable(ds, ids)
    out.parent.mkdir(parents=True, exist_ok=True)
    side = sidecar_path(out)
    header = config.header()
    done = read_sidecar(side, header)
    if side.exists():
        _end_line(side)
    else:
        _append_line(side, {"header": header})
    todo = [i for i in ids if i not in done]
    t0 = time.perf_counter()
    data = str(Path(config.data).resolve())
    episodes: str | None = None
    if config.episodes_dir is not None:
        folder = episodes_folder(config.episodes_dir, config.planner.name, config.episode.mode)
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise InputError(
                f"--save-episodes {config.episodes_dir}: cannot write ({e.strerror or e})"
            ) from None
        episodes = str(folder.resolve())

    new_steps = [0]
    bar = _ProgressBar(ids, done, config.planner.name, enabled=progress)

    def record(entry: dict[str, Any]) -> None:
        _append_line(side, entry)
        new_steps[0] += int(entry.get("steps", 0)) if "error" not in entry else 0
        done[entry["id"]] = entry
        bar.add(entry)

    if config.ray_address is not None:
        _run_ray(config, data, todo, record, episodes)
    elif config.workers == 1:
        with _threads_here(config.threads), _crash_reports(side):
            for sid in todo:
                _append_line(side, {"started": sid})
                try:
                    entry = simulate_one(data, sid, config.planner, config.episode, episodes)
                except BaseException:
                    _append_line(side, {"aborted": sid})
                    raise
                record(entry)
    else:
        _run_pool(config, data, todo, record, episodes)
    bar.close()
    wall = time.perf_counter() - t0
    entries = [done[i] for i in ids]
    types_of = ds.scenario_types() if any("error" in e for e in entries) else None
    result = _aggregate(config, entries, wall, new_steps[0], types_of)
    if episodes is not None:
        _add_episodes(result, Path(episodes), out)
    _atomic_write_json(out, result)
    side.unlink(missing_ok=True)
    return result


def _add_episodes(result: dict[str, Any], folder: Path, out: Path) -> None:
    """``settings.episodes_dir`` and ``episodes`` (scenario id -> file) of the result JSON, paths
    relative to its folder where inside it: the scored scenarios whose episode file is there (a
    resumed run's earlier scenarios too, where that run saved them)."""
    result["settings"]["episodes_dir"] = _relative(folder, out.parent)
    files = {}
    for e in result["per_scenario"]:
        p = folder / episode_file_name(e["id"])
        if p.is_file():
            files[e["id"]] = _relative(p, out.parent)
    result["episodes"] = files


Record = Callable[[dict[str, Any]], None]


def _pool_round(
    config: SimulateConfig,
    data: str,
    queue: list[str],
    workers: int,
    record: Record,
    episodes: str | None = None,
) -> list[str]:
    """Run scenarios taken from the front of ``queue`` on a fresh pool of ``workers`` processes,
    at most ``workers`` in flight (so that every submitted scenario is running), until the queue
    is empty (returns []) or a worker dies (returns the ids in flight then, in submission order;
    they are not recorded, the scenarios that finished before are)."""
    pool = ProcessPoolExecutor(
        workers,
        mp_context=get_context("spawn"),
        initializer=_init_worker,
        initargs=(config.threads, os.getpid()),
    )
    running: dict[Future[dict[str, Any]], str] = {}
    try:
        while queue or running:
            while queue and len(running) < workers:
                try:
                    fut = pool.submit(simulate_one, data, queue[0], config.planner, config.episode, episodes)
                except BrokenProcessPool:
                    if not running:  # nothing in flight to blame: the pool cannot start workers
                        raise
                    break
                running[fut] = queue.pop(0)
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            if any(isinstance(f.exception(), BrokenProcessPool) for f in finished):
                wait(running)  # a broken pool fails every future it holds at once
                suspects = []
                for fut, sid in running.items():
                    if isinstance(fut.exception(), BrokenProcessPool):
                        suspects.append(sid)
                    else:
                        record(fut.result())
                return suspects
            for fut in finished:
                record(fut.result())
                del running[fut]
        return []
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _run_pool(
    config: SimulateConfig, data: str, todo: list[str], record: Record, episodes: str | None = None
) -> None:
    """The process-pool backend: ``config.workers`` processes; a scenario whose worker dies is
    found by running the scenarios in flight at that moment again, one at a time (module
    docstring), and recorded as failed with :data:`DIED`."""
    queue = list(todo)
    while queue:
        suspects = _pool_round(config, data, queue, config.workers, record, episodes)
        for sid in suspects:
            if _pool_round(config, data, [sid], 1, record, episodes):
                record({"id": sid, "error": DIED})


def _run_ray(
    config: SimulateConfig, data: str, todo: list[str], record: Record, episodes: str | None = None
) -> None:
    try:
        import ray
    except ImportError:
        raise InputError("--ray: ray is not installed (pip install 'int2planner[ray]')") from None
    started = False
    if not ray.is_initialized():
        address = None if config.ray_address in ("", "local") else config.ray_address
        cpus = config.workers * config.threads if address is None else None
        ray.init(address=address, num_cpus=cpus, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=config.threads, max_retries=0)(_simulate_ray)
        pending = [
            remote.remote(config.threads, data, sid, config.planner, config.episode, episodes) for sid in todo
        ]
        ids = dict(zip(pending, todo))
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            try:
                record(ray.get(ready[0]))
            except (ray.exceptions.WorkerCrashedError, ray.exceptions.OutOfMemoryError):
                record({"id": ids[ready[0]], "error": DIED})  # max_retries=0: the task is not redone
    finally:
        if started:
            ray.shutdown()


def mode_of(text: str) -> Mode:
    try:
        return Mode(text)
    except ValueError:
        raise InputError(f"--mode {text}: expected nonreactive or reactive") from None


__all__ = [
    "PlannerSpec",
    "SimulateConfig",
    "asdict",
    "episode_files",
    "episodes_folder",
    "run_simulation",
    "simulate_one",
]
