"""Closed-loop simulation throughput: planner steps per second and where the time goes.

Runs ``simulate`` (non-reactive) for each planner with 1 and 2 worker processes on the same
scenarios and prints steps/s and the share of time in SUMO, features + planner, the controller
and the metrics. Usage::

    python benchmarks/bench_simulate.py [--data DIR] [--scenarios 6] [--planners idm int2planner]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from int2planner.cli import main
from int2planner.simulation.runner import PlannerSpec, SimulateConfig, run_simulation


def _dataset(folder: Path, scenarios: int) -> Path:
    out = folder / "ds"
    args = ["generate", "--out", str(out), "--network", "grid", "--seed", "7", "--scenarios", str(scenarios)]
    args += ["--horizon-s", "15", "--grid-size", "3", "--warmup-s", "40", "--record-s", "60", "--quiet"]
    if main(args) != 0:
        raise SystemExit("generate failed")
    return out


def main_bench() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--scenarios", type=int, default=6)
    ap.add_argument("--planners", nargs="+", default=["idm", "int2planner"])
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "simulate.json")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data or _dataset(Path(tmp), args.scenarios)
        for planner in args.planners:
            for workers in (1, 2):
                config = SimulateConfig(data=data, planner=PlannerSpec(planner), workers=workers)
                try:
                    r = run_simulation(config, Path(tmp) / f"{planner}-{workers}.json")
                except Exception as e:  # e.g. a learned planner without a bundled checkpoint
                    print(f"{planner}: skipped ({type(e).__name__}: {e})")
                    break
                row = {
                    "planner": planner,
                    "workers": workers,
                    "scenarios": r["scenarios"],
                    "failed": len(r["failed"]),
                    "score": round(r["score"], 4),
                    "wall_s": r["wall_s"],
                    "steps_per_s": r["steps_per_s"],
                    "time_share": r["time_share"],
                }
                rows.append(row)
                print(json.dumps(row))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main_bench()
