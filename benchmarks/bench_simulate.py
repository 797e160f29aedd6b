"""Closed-loop simulation throughput: planner steps per second and where the time goes.

Runs ``simulate`` (non-reactive) for each planner (int2planner once per ``--runtimes`` entry)
with each ``--workers`` count on the same scenarios and prints steps/s, the ratio to IDM's steps/s
at the same worker count in the same run, and the share of time in SUMO, features + planner, the
controller and the metrics. The ONNX export of ``--runtimes onnx`` is made (and cached) before the
timed runs, as a second ``simulate`` run finds it. Usage::

    python benchmarks/bench_simulate.py [--data DIR] [--max-scenarios 20] [--workers 1 2]
        [--planners idm int2planner] [--runtimes torch onnx]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from int2planner.cli import main
from int2planner.simulation.runner import PlannerSpec, SimulateConfig, run_simulation
from int2planner.store import Dataset


def _dataset(folder: Path, scenarios: int) -> Path:
    out = folder / "ds"
    args = ["generate", "--out", str(out), "--network", "grid", "--seed", "7", "--scenarios", str(scenarios)]
    args += ["--horizon-s", "15", "--grid-size", "3", "--warmup-s", "40", "--record-s", "60", "--quiet"]
    if main(args) != 0:
        raise SystemExit("generate failed")
    return out


def _load_average() -> list[float] | None:
    try:
        return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return None


def main_bench() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--scenarios", type=int, default=6, help="Scenarios to generate without --data.")
    ap.add_argument("--max-scenarios", type=int, default=None, help="The first N scenarios of --data.")
    ap.add_argument("--planners", nargs="+", default=["idm", "int2planner"])
    ap.add_argument("--runtimes", nargs="+", default=["torch"], help="int2planner's: torch and / or onnx.")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "simulate.json")
    args = ap.parse_args()
    rows = []
    load_before = _load_average()
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data or _dataset(Path(tmp), args.scenarios)
        ids = Dataset(data).ids()
        ids = tuple(ids[: args.max_scenarios]) if args.max_scenarios else None
        runs = []
        for planner in args.planners:
            for runtime in args.runtimes if planner == "int2planner" else ["torch"]:
                runs.append((planner, runtime))
        for planner, runtime in runs:
            if runtime == "onnx":  # the export is made once and cached, not in the timed workers
                PlannerSpec(planner, runtime=runtime).build()
        idm_rate: dict[int, float] = {}
        for workers in args.workers:
            for planner, runtime in runs:
                spec = PlannerSpec(planner, runtime=runtime)
                config = SimulateConfig(data=data, planner=spec, workers=workers, scenario_ids=ids)
                name = f"{planner}-{runtime}-{workers}"
                t = time.perf_counter()
                try:
                    r = run_simulation(config, Path(tmp) / f"{name}.json")
                except Exception as e:  # e.g. a learned planner without a bundled checkpoint
                    print(f"{name}: skipped ({type(e).__name__}: {e})")
                    continue
                row = {
                    "planner": planner,
                    "runtime": runtime,
                    "workers": workers,
                    "scenarios": r["scenarios"],
                    "failed": len(r["failed"]),
                    "score": round(r["score"], 4),
                    "wall_s": r["wall_s"],
                    "setup_and_run_s": round(time.perf_counter() - t, 2),
                    "steps_per_s": r["steps_per_s"],
                    "time_share": r["time_share"],
                    "load_average_after": _load_average(),
                }
                if planner == "idm":
                    idm_rate[workers] = r["steps_per_s"]
                if workers in idm_rate and r["steps_per_s"]:
                    row["steps_per_s_over_idm"] = round(r["steps_per_s"] / idm_rate[workers], 3)
                rows.append(row)
                print(json.dumps(row), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"load_average_before": load_before, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main_bench()
