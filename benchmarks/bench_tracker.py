"""Cost of plan execution: one closed-loop tracker step and PDM-Closed's proposal rollout.

    python benchmarks/bench_tracker.py [--repeats 200]

- ``step``: ``track(state, plan, 1)`` on one 80-pose plan, what the closed loop does every 0.1 s
  (the fit of the whole plan included);
- ``rollout``: ``track(states, plans, 80)`` on 15 plans of 80 poses, PDM-Closed's per-step work.

The floor is the arithmetic of the fits: the batched curvature solve (T^3 / 3 per plan, T = 89
rows with the padding) and the smoother products, over the machine's measured float64 matmul
rate. Prints the medians and writes ``benchmarks/results/tracker.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from int2planner.dynamics import LQRTracker, track


def _median_s(fn, repeats: int) -> float:
    fn()
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return float(np.median(out))


def _matmul_rate() -> float:
    a = np.random.default_rng(0).normal(size=(512, 512))
    s = _median_s(lambda: a @ a, 20)
    return 2 * 512**3 / s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=200)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    t = np.arange(1, 81) * 0.1
    plan = np.stack([10.0 * t + rng.normal(0, 0.13, 80), rng.normal(0, 0.13, 80), np.zeros(80)], -1)[None]
    state = np.array([[0.0, 0.0, 0.0, 10.0, 0.0]])
    plans = np.repeat(plan, 15, 0)
    states = np.repeat(state, 15, 0)
    tracker = LQRTracker()  # one per episode / planner, as simulation and PDM-Closed keep it
    step = _median_s(lambda: track(state, plan, 1, tracker=tracker), args.repeats)
    rollout = _median_s(lambda: track(states, plans, 80, tracker=tracker), max(5, args.repeats // 20))
    rate = _matmul_rate()
    n = 89
    flops_fit = n**3 / 3 + 2 * 2 * n * n + n * n  # curvature solve + position smoother + heading smoother
    res = {
        "machine": platform.processor() or platform.machine(),
        "step_ms": round(step * 1e3, 3),
        "rollout_15x80_ms": round(rollout * 1e3, 2),
        "matmul_gflops": round(rate / 1e9, 1),
        "fit_floor_us": round(flops_fit / rate * 1e6, 2),
        "rollout_fit_floor_us": round(15 * flops_fit / rate * 1e6, 2),
    }
    print(json.dumps(res, indent=1))
    out = Path(__file__).parent / "results" / "tracker.json"
    out.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
