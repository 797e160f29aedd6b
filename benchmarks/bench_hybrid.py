"""Int2Planner*'s cost (docs/hybrid.md, BENCHMARKS.md "Int2Planner*").

1. The longitudinal fit: our active-set QP (``fit_profile``) against scipy's ``lsq_linear``
   (bvls) on the same 200 random bounded problems (T = 80, an upper bound on a random tail),
   checked equal to 1e-6 m. The floor: one Cholesky factorisation and solve of the 80 x 80
   system (T^3 / 3 + 2 T^2 flops) over the float64 matmul rate measured in the same run.
2. One planning step: ``int2planner`` against ``int2planner_hybrid`` (the same network) and the
   hybrid with its earlier selection rule (the first clean one of the 3 most confident modes) on
   the first ``--scenarios`` scenarios of ``--data``, ``--steps`` inputs each, alternating them;
   wall and CPU time (``time.thread_time``) of each call.

    OMP_NUM_THREADS=1 python benchmarks/bench_hybrid.py --data runs/data/cl_grid_s9
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
from scipy.optimize import lsq_linear

from int2planner.planners.base import PlannerInitialization, planner_input_from_scenario
from int2planner.planners.int2planner_hybrid import (
    HybridConfig,
    Int2PlannerHybrid,
    fit_profile,
    profile_matrix,
)
from int2planner.planners.registry import make_planner
from int2planner.store import Dataset

T = 80


def _problems(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        target = np.cumsum(rng.uniform(0.0, 1.5, T))
        ub = np.full(T, np.inf)
        k = int(rng.integers(5, 70))
        ub[k:] = target[k] - rng.uniform(0.0, 10.0)
        yield target, np.maximum(np.minimum.accumulate(ub[::-1])[::-1], 0.0)


def bench_fit(n: int) -> dict:
    a_acc, k_acc = profile_matrix(T, 0.1, 2)
    a_jerk, k_jerk = profile_matrix(T, 0.1, 3)
    known = np.array([-1.6 + 0.01, -0.8 + 0.0025, 0.0])
    ours, theirs, worst = [], [], 0.0
    for target, ub in _problems(n):
        t0 = time.perf_counter()
        x = fit_profile(target, 0.0, 8.0, 0.5, 1.0, 0.3, 0.0, ub)
        t1 = time.perf_counter()
        a = np.concatenate([np.eye(T), a_acc, np.sqrt(0.3) * a_jerk])
        b = np.concatenate([target, -(k_acc @ known), -np.sqrt(0.3) * (k_jerk @ known)])
        t2 = time.perf_counter()
        ref = lsq_linear(a, b, bounds=(np.zeros(T), np.maximum(ub, 1e-12)), method="bvls", tol=1e-12).x
        t3 = time.perf_counter()
        ours.append(t1 - t0)
        theirs.append(t3 - t2)
        worst = max(worst, float(np.abs(x - ref).max()))
    m = np.random.default_rng(1).standard_normal((512, 512))
    best = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        m @ m
        best = min(best, time.perf_counter() - t0)
    rate = 2 * 512**3 / best
    floor = (T**3 / 3 + 2 * T**2) / rate
    return {
        "ours_ms_median": 1e3 * float(np.median(ours)),
        "scipy_bvls_ms_median": 1e3 * float(np.median(theirs)),
        "speedup": float(np.median(theirs) / np.median(ours)),
        "max_abs_diff_m": worst,
        "float64_gflops": rate / 1e9,
        "floor_ms": 1e3 * floor,
    }


def bench_step(data: Path, scenarios: int, steps: int) -> dict:
    ds = Dataset(data)
    planners = {name: make_planner(name) for name in ("int2planner", "int2planner_hybrid")}
    # the selection rule before docs/hybrid.md's "by progress": the first clean of the 3 most confident
    planners["int2planner_hybrid_confidence"] = Int2PlannerHybrid(
        planners["int2planner"],  # type: ignore[arg-type]
        HybridConfig(selection="confidence", candidates=3),
    )
    times: dict[str, list[float]] = {name: [] for name in planners}
    cpu: dict[str, list[float]] = {name: [] for name in planners}
    for sid in ds.ids()[:scenarios]:
        sc = ds.get(sid)
        init = PlannerInitialization(map=sc.map, route=sc.route)
        for p in planners.values():
            p.initialize(init)
        for k in range(steps):
            pi = planner_input_from_scenario(sc, sc.current_index + k)
            for name, p in planners.items():
                t0, c0 = time.perf_counter(), time.thread_time()
                p.compute_trajectory(pi)
                times[name].append(time.perf_counter() - t0)
                cpu[name].append(time.thread_time() - c0)
    out = {f"{n}_ms_median": 1e3 * float(np.median(v)) for n, v in times.items()}
    out |= {f"{n}_cpu_ms_median": 1e3 * float(np.median(v)) for n, v in cpu.items()}
    out |= {f"{n}_ms_p95": 1e3 * float(np.percentile(v, 95)) for n, v in times.items()}
    out["steps"] = len(times["int2planner"])
    out["ratio_hybrid_to_pure"] = out["int2planner_hybrid_ms_median"] / out["int2planner_ms_median"]
    out["ratio_hybrid_to_confidence_rule"] = (
        out["int2planner_hybrid_cpu_ms_median"] / out["int2planner_hybrid_confidence_cpu_ms_median"]
    )
    return out


def _cpu_name() -> str:
    """The CPU's model name as lscpu prints it (from /proc/cpuinfo)."""
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
    except OSError:
        names = []
    return names[0] if names else "unknown"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=Path("runs/data/cl_grid_s9"))
    ap.add_argument("--problems", type=int, default=200)
    ap.add_argument("--scenarios", type=int, default=10)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/hybrid.json"))
    args = ap.parse_args()
    res = {
        "machine": _cpu_name(),
        "date": time.strftime("%Y-%m-%d"),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "fit": bench_fit(args.problems),
        "step": bench_step(args.data, args.scenarios, args.steps),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
