"""Throughput of ``int2planner generate`` against its floor, the bare SUMO simulation.

Measures, on the machine it runs on:
1. a bare ``sumo`` run (the binary, no recording) of one run's network, demand and duration;
2. the same run through libsumo with recording (``record_run``) and the window building;
3. end-to-end ``int2planner generate`` (a subprocess, writing included) with 1 and 2 workers;
4. peak memory (max RSS) of ``generate`` for two dataset sizes, to show it is flat in N.

Usage: python benchmarks/bench_generate.py [--scenarios 1000] [--out benchmarks/results/generate.json]

With ``--per-network``: per network (generated kinds and .net.xml files) and dataset size (40, 200
scenarios), one worker, the end-to-end ``generate`` time (its own process, writing included) with
the phases of its runs (network, demand, warm-up, recording, window building, writing, process
start), against the floor: a bare ``sumo`` binary run of run 0's network, demand and simulated
duration, measured in the same invocation. ``--compare-src OLD/src`` runs the same generate with
another source tree (e.g. a ``git worktree`` of the previous commit) alternately with this one;
``--fast C`` adds a variant with ``candidates_per_scenario=C`` (early end of the recording: the
data differ), whose floor is a bare run of the duration it simulated.

    python benchmarks/bench_generate.py --per-network --networks grid,runs/osm/krems.net.xml \
        --sizes 40,200 --compare-src /tmp/gen_old/src --fast 20
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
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


# one generate in its own process: the config as JSON in argv[1]; prints the wall time of
# generate_dataset and the stats of every run (run_unit wrapped) as JSON on stdout
PHASE_WRAPPER = """
import json, sys, time
t_proc = time.perf_counter()
import int2planner.sources.sumo.generate as g
kw = json.loads(sys.argv[1]); out = kw.pop("out")
real = g.run_unit
runs = []
def run_unit(*a, **k):
    t = time.perf_counter()
    r = real(*a, **k)
    runs.append({**r.stats, "run_wall_s": time.perf_counter() - t})
    return r
g.run_unit = run_unit
t = time.perf_counter()
out = __import__("pathlib").Path(out)
m = g.generate_dataset(g.GenerateConfig(**kw), out, overwrite=True, progress=False)
print("PHASES", json.dumps({"generate_s": time.perf_counter() - t, "import_s": t - t_proc, "runs": runs,
      "scenarios": m["scenarios"]}))
"""


def _children_cpu() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _loadavg() -> float:
    return float(Path("/proc/loadavg").read_text().split()[0])


def _phases(out: Path, config: dict, src: str | None) -> dict:
    """One generate (its own process, ``src`` first on PYTHONPATH when given): wall [s], phases."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    load0 = _loadavg()
    cpu0 = _children_cpu()
    t = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", PHASE_WRAPPER, json.dumps({**config, "out": str(out)})],
        capture_output=True,
        text=True,
        env=env,
    )
    wall = time.perf_counter() - t
    cpu = _children_cpu() - cpu0
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    res = json.loads([ln for ln in proc.stdout.splitlines() if ln.startswith("PHASES")][-1][7:])
    runs = res["runs"]

    def total(key: str) -> float:
        return sum(r.get(key, 0.0) for r in runs)

    phases = {
        "network_s": total("network_s"),
        "demand_s": total("demand_s") if "demand_s" in runs[0] else total("setup_s") - total("network_s"),
        "sim_s": total("sim_s"),
        "build_s": total("build_s"),
    }
    for key in ("sim_load_s", "sim_warmup_s", "sim_record_s", "sim_boxes_s"):
        if key in runs[0]:
            phases[key] = total(key)
    if "network_s" not in runs[0]:  # a tree before the split of setup_s: network + demand together
        phases["network_s"] = None
        phases["demand_s"] = None
        phases["setup_s"] = total("setup_s")
    phases["writing_and_checks_s"] = res["generate_s"] - total("run_wall_s")
    phases["process_start_s"] = wall - res["generate_s"]
    return {
        "wall_s": wall,
        "cpu_s": cpu,  # user + system time of the process and its children (less load-sensitive)
        "windows_per_s": res["scenarios"] / wall,
        "scenarios": res["scenarios"],
        "runs": len(runs),
        "recorded_s": [r.get("recorded_s", config.get("record_s", 120.0)) for r in runs],
        "agents": [r["agents"] for r in runs],
        "candidates": [r["candidates"] for r in runs],
        "phases": phases,
        "loadavg_before_after": [load0, _loadavg()],
    }


def _bare_sumo(
    network_arg: str, folder: Path, cfg: GenerateConfig, simulated_s: float
) -> tuple[float, float]:
    """Wall and CPU time [s] of the ``sumo`` binary on run 0's network and demand, ``simulated_s``
    long."""
    run_seed = cfg.seed * 1000
    folder.mkdir(parents=True, exist_ok=True)
    if network_arg in network.NETWORK_KINDS:
        net_path = network.generate_network(network_arg, run_seed, folder / "net.net.xml", cfg.grid_size)
    else:
        net_path = folder / Path(network_arg).name
        shutil.copyfile(network_arg, net_path)
    files = demand.write_trips(net_path, folder, run_seed, cfg.warmup_s + cfg.record_s, cfg.density_scale)
    add = ",".join(str(f) for f in files if f.name.endswith(".add.xml"))
    routes = ",".join(str(f) for f in files if not f.name.endswith(".add.xml"))
    cmd = [binary("sumo"), "-n", str(net_path), "--additional-files", add, "-r", routes, "--begin", "0"]
    cpu0 = _children_cpu()
    t = time.perf_counter()
    subprocess.run(
        [*cmd, "--end", f"{simulated_s + 1.0:.1f}", *sumo_options(run_seed)],
        check=True,
        capture_output=True,
        env=sumo_env(),
    )
    return time.perf_counter() - t, _children_cpu() - cpu0


def per_network(args: argparse.Namespace) -> None:
    res: dict = {
        "machine": _cpu_name(),
        "python": platform.python_version(),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "compare_src": args.compare_src,
        "fast_candidates_per_scenario": args.fast,
        "rows": [],
    }
    sizes = [int(x) for x in args.sizes.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for net_arg in args.networks.split(","):
            name = Path(net_arg).name.split(".")[0]
            cfg = GenerateConfig(network=net_arg, seed=0, scenarios=max(sizes))
            duration = cfg.warmup_s + cfg.record_s
            wall, cpu = _bare_sumo(net_arg, folder / f"bare-{name}", cfg, duration)
            row: dict = {"network": name, "bare_sumo_s": wall, "bare_sumo_cpu_s": cpu}
            row["bare_sumo_simulated_s"] = duration
            variants: list[tuple[str, str | None, dict]] = [("new", None, {})]
            if args.compare_src:
                variants.insert(0, ("old", args.compare_src, {}))
            if args.fast:
                variants.append(("fast", None, {"candidates_per_scenario": args.fast}))
            for i, n in enumerate(sizes):
                for rnd in range(args.rounds):
                    order = variants if (i + rnd) % 2 == 0 else variants[::-1]  # alternate old/new
                    for label, src, extra in order:
                        config = {"network": net_arg, "seed": 0, "scenarios": n, "workers": 1, **extra}
                        m = _phases(folder / f"ds-{name}-{label}-{n}", config, src)
                        m["ratio_to_bare_sumo"] = m["wall_s"] / (m["runs"] * row["bare_sumo_s"])
                        if label == "fast":
                            simulated = cfg.warmup_s + max(m["recorded_s"])
                            floor, floor_cpu = _bare_sumo(
                                net_arg, folder / f"bare-{name}-fast", cfg, simulated
                            )
                            m["bare_sumo_same_duration_s"] = floor
                            m["bare_sumo_same_duration_cpu_s"] = floor_cpu
                            m["bare_sumo_same_duration_simulated_s"] = simulated
                            m["ratio_to_bare_sumo"] = m["wall_s"] / (m["runs"] * floor)
                        m["data"] = _data_summary(folder / f"ds-{name}-{label}-{n}")
                        row[f"{label}_{n}_round{rnd}"] = m
                        print(
                            name, label, n, f"{m['wall_s']:.1f} s", f"{m['windows_per_s']:.1f}/s", flush=True
                        )
                if args.compare_src:  # the same data? (shards and maps byte for byte)
                    row[f"identical_old_new_{n}"] = _same_files(
                        folder / f"ds-{name}-old-{n}", folder / f"ds-{name}-new-{n}"
                    )
            res["rows"].append(row)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(res, indent=1))
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir(exist_ok=True)
    print(json.dumps(res, indent=1))


def _data_summary(out: Path) -> dict:
    """What a faster path could change: traffic around the ego, how many distinct egos and
    start times the windows come from."""
    import numpy as np

    from int2planner.store import Dataset

    agents, moving, speed, egos, starts = [], [], [], set(), set()
    for s in Dataset(out):
        a, c = s.agents, s.current_index
        agents.append(int(a.valid[:, c].sum()))
        v = a.speed[:, c][a.valid[:, c]]
        moving.append(float((v > 0.5).mean()))
        speed.append(float(a.speed[s.ego_index, c]))
        head, start = s.scenario_id.rsplit("_", 1)  # {run tag}_{ego id}_{first step}
        egos.add(head)
        starts.add((head.split("_", 1)[0], start))
    return {
        "agents_at_t0_mean": float(np.mean(agents)),
        "moving_share_at_t0_mean": float(np.mean(moving)),
        "ego_speed_at_t0_mean": float(np.mean(speed)),
        "distinct_egos": len(egos),
        "distinct_start_times": len(starts),
    }


def _same_files(a: Path, b: Path) -> bool:
    from int2planner.store import Dataset

    da, db = Dataset(a), Dataset(b)
    files_a = da.shard_files + [da.root / f for f in da.manifest["maps"].values()]
    files_b = db.shard_files + [db.root / f for f in db.manifest["maps"].values()]
    return len(files_a) == len(files_b) and all(
        fa.read_bytes() == fb.read_bytes() for fa, fb in zip(files_a, files_b, strict=True)
    )


def _cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                return f"{line.split(':', 1)[1].strip()}, {os.cpu_count()} cores"
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenarios", type=int, default=1000)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--per-network", action="store_true", help="the per-network table (module docstring)")
    ap.add_argument("--networks", default="grid,random,spider")
    ap.add_argument("--sizes", default="40,200")
    ap.add_argument("--compare-src", default=None, help="another source tree to time alternately")
    ap.add_argument("--fast", type=float, default=0.0, help="candidates_per_scenario of a faster variant")
    ap.add_argument("--rounds", type=int, default=1)
    args = ap.parse_args()
    if args.per_network:
        args.out = args.out or Path("benchmarks/results/generate_networks.json")
        per_network(args)
        return
    args.out = args.out or Path("benchmarks/results/generate.json")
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
