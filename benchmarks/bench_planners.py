"""Milliseconds per ``compute_trajectory`` of the rule-based planners on generated scenarios.

    python benchmarks/bench_planners.py --data DIR [--planners idm pdm_closed] [--max-scenarios 100]

Generates a small grid dataset into a temporary folder when ``--data`` is not given. Prints one
line per planner (mean, median, p95 ms; initialisation excluded) and writes
``benchmarks/results/planners.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from int2planner.cli import main as cli_main
from int2planner.planners.base import initialization_for, planner_input_from_scenario
from int2planner.planners.registry import make_planner
from int2planner.store import Dataset


def bench(data: Path, names: list[str], max_scenarios: int) -> dict[str, dict[str, float]]:
    scenarios = []
    for sc in Dataset(data):
        scenarios.append(sc)
        if len(scenarios) >= max_scenarios:
            break
    inputs = [planner_input_from_scenario(sc) for sc in scenarios]
    out = {}
    for name in names:
        planner = make_planner(name)
        ms = []
        for sc, inp in zip(scenarios, inputs):
            planner.initialize(initialization_for(planner, sc))
            t0 = time.perf_counter()
            planner.compute_trajectory(inp)
            ms.append((time.perf_counter() - t0) * 1e3)
        a = np.array(ms[1:] if len(ms) > 1 else ms)  # the first call warms caches
        out[name] = {
            "calls": len(a),
            "mean_ms": float(a.mean()),
            "median_ms": float(np.median(a)),
            "p95_ms": float(np.percentile(a, 95)),
            "mean_agents": float(np.mean([i.history.num_agents for i in inputs])),
        }
        r = out[name]
        print(f"{name:<18} {r['mean_ms']:7.2f} ms mean  {r['median_ms']:7.2f} median  {r['p95_ms']:7.2f} p95")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--planners", nargs="+", default=["idm", "pdm_closed"])
    ap.add_argument("--max-scenarios", type=int, default=100)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            data = Path(tmp) / "grid"
            gen = ["generate", "--out", str(data), "--network", "grid", "--grid-size", "3", "--quiet"]
            cli_main([*gen, "--warmup-s", "40", "--record-s", "60", "--scenarios", str(args.max_scenarios)])
        results = bench(data, args.planners, args.max_scenarios)
    res_dir = Path(__file__).parent / "results"
    res_dir.mkdir(exist_ok=True)
    record = {"machine": platform.processor() or platform.machine(), "planners": results}
    (res_dir / "planners.json").write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
