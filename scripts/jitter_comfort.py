"""Comfort of log replay with and without fresh plan jitter, per scenario (docs/benchmark.md).

Runs each scenario closed loop (non-reactive) twice: the logged future as the plan, and the same
plan with N(0, 0.2 m) position and N(0, 0.05 rad) heading noise drawn anew at every step; prints
which comfort bounds each run breaks and the largest |value| of each comfort signal.

    python scripts/jitter_comfort.py --data runs/data/cl_grid_s9 --limit 6
"""

from __future__ import annotations

import argparse

import numpy as np

from int2planner.metrics.closed_loop import EpisodeContext
from int2planner.metrics.closed_loop.comfort import comfort_checks, comfort_signals
from int2planner.planners.diagnostic import JitteryLogReplay
from int2planner.planners.simple import LogReplayPlanner
from int2planner.simulation.episode import EpisodeConfig, run_episode
from int2planner.store import Dataset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--limit", type=int, default=6)
    args = ap.parse_args()
    ds = Dataset(args.data)
    counts = {"log_replay": 0, "jittery": 0}
    ids = ds.ids()[: args.limit]
    for sid in ids:
        sc = ds.get(sid)
        net = ds.map_file(sc.map.map_id, ".net.xml.gz")
        for name, planner in (("log_replay", LogReplayPlanner()), ("jittery", JitteryLogReplay())):
            ctx = EpisodeContext(run_episode(sc, net, planner, EpisodeConfig()).log)
            broken = [k for k, ok in comfort_checks(ctx).items() if not ok]
            peaks = {k: round(float(np.abs(v).max()), 2) for k, v in comfort_signals(ctx).items()}
            counts[name] += bool(broken)
            print(sid, name, "breaks", broken or "nothing", peaks, flush=True)
    print(f"uncomfortable of {len(ids)}: " + ", ".join(f"{k} {v}" for k, v in counts.items()))


if __name__ == "__main__":
    main()
