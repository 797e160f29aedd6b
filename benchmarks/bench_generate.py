"""Throughput of ``int2planner generate`` against its floor, the bare SUMO simulation.

Measures, on the machine it runs on:
1. a bare ``sumo`` run (the binary, no recording) of one run's network, demand and duration;
2. the same run through libsumo with recording (``record_run``) and the window building;
3. end-to-end ``int2planner generate`` (a subprocess, writing included) with 1 and 2 workers;
4. peak memory (max RSS) of ``generate`` for two dataset sizes, to show it is flat in N.

Usage: python benchmarks/bench_generate.py [--scenarios 1000] [--out benchmarks/results/generate.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from int2planner.sources.sumo import demand, network
from int2planner.sources.sumo.generate import GenerateConfig, run_unit
from int2planner.sources.sumo.recorder import record_run, sumo_options
from int2planner.sources.sumo.tools import binary, sumo_env

RSS_WRAPPER = (
    "import resource, sys; from int2planner.cli import main; rc = main(sys.argv[1:]); "
    "print('MAXRSS_KB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, "
    "resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, file=sys.stderr); sys.exit(rc)"
)


def _generate(out: Path, scenarios: int, workers: int) -> tuple[float, int]:
    """Wall time [s] and peak RSS [KB] of one generate run (its own process and workers)."""
    cmd = [
        sys.executable,
        "-c",
        RSS_WRAPPER,
        "generate",
        "--out",
        str(out),
        "--network",
        "grid",
        "--seed",
        "0",
        "--scenarios",
        str(scenarios),
        "--workers",
        str(workers),
        "--quiet",
        "--overwrite",
    ]
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t
    line = [ln for ln in proc.stderr.splitlines() if ln.startswith("MAXRSS_KB")][-1].split()
    return wall, max(int(line[1]), int(line[2]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenarios", type=int, default=1000)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/generate.json"))
    args = ap.parse_args()
    cfg = GenerateConfig(network="grid", seed=0, scenarios=args.scenarios)
    res: dict = {"machine": platform.processor() or platform.machine(), "python": platform.python_version()}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        net_path = network.generate_network("grid", 0, folder / "net.net.xml", cfg.grid_size)
        net = network.read_network(net_path, "bench")
        files = demand.write_trips(net_path, folder, 0, cfg.warmup_s + cfg.record_s)
        add = ",".join(str(f) for f in files if f.name.endswith(".add.xml"))
        routes = ",".join(str(f) for f in files if not f.name.endswith(".add.xml"))
        end = cfg.warmup_s + cfg.record_s + 1.0
        t = time.perf_counter()
        subprocess.run(
            [
                binary("sumo"),
                "-n",
                str(net_path),
                "--additional-files",
                add,
                "-r",
                routes,
                "--begin",
                "0",
                "--end",
                f"{end:.1f}",
                *sumo_options(0),
            ],
            check=True,
            capture_output=True,
            env=sumo_env(),
        )
        res["bare_sumo_s"] = time.perf_counter() - t
        t = time.perf_counter()
        rec = record_run(net_path, files, net, 0, cfg.warmup_s, cfg.record_s)
        res["libsumo_record_s"] = time.perf_counter() - t
        res["agents_recorded"] = len(rec.ids)
    t = time.perf_counter()
    unit = run_unit(cfg, 0, cfg.max_per_run)
    res["one_run_s"] = time.perf_counter() - t
    res["one_run_windows"] = len(unit.scenarios)
    res["one_run_stats"] = unit.stats
    res["build_ms_per_window"] = 1000 * unit.stats["build_s"] / max(len(unit.scenarios), 1)
    runs = -(-args.scenarios // cfg.max_per_run)
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            wall, rss = _generate(Path(tmp) / f"w{workers}", args.scenarios, workers)
            res[f"generate_w{workers}_s"] = wall
            res[f"generate_w{workers}_windows_per_s"] = args.scenarios / wall
            res[f"generate_w{workers}_maxrss_mb"] = rss / 1024
        for n in (cfg.max_per_run, 3 * cfg.max_per_run):
            _, rss = _generate(Path(tmp) / f"n{n}", n, 1)
            res[f"maxrss_mb_{n}_scenarios"] = rss / 1024
    res["runs"] = runs
    res["ratio_generate_w1_to_bare_sumo"] = res["generate_w1_s"] / (runs * res["bare_sumo_s"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
