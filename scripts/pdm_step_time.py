"""Planning-step time of PDM-Closed now against an earlier commit's, on the same scenario.

The earlier ``planners/pdm_closed.py`` is taken from git into a temporary module (it must work with
today's other modules); both run the first STEPS steps of the scenario closed loop (non-reactive),
alternately, twice, and the median / 90th percentile / largest step times are printed.

    python scripts/pdm_step_time.py runs/data/cl_grid_s9 grid-s9-r000_car_55_00480 --old 74ee976
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from _gitrev import module_at

from int2planner.planners.pdm_closed import PDMClosedPlanner
from int2planner.simulation.episode import EpisodeConfig, run_episode
from int2planner.store import Dataset


def _old_class(rev: str):
    return module_at(rev, "src/int2planner/planners/pdm_closed.py", "pdm_closed_old").PDMClosedPlanner


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("scenario")
    ap.add_argument("--old", required=True, help="git revision of the earlier pdm_closed.py")
    ap.add_argument("--steps", type=int, default=60)
    args = ap.parse_args()
    ds = Dataset(args.data)
    sc = ds.get(args.scenario)
    classes = {"old": _old_class(args.old), "now": PDMClosedPlanner}
    for name in ("old", "now", "old", "now"):
        planner = classes[name]()
        times: list[float] = []
        inner = planner.compute_trajectory

        def timed(planner_input, inner=inner, times=times):
            t = time.perf_counter()
            out = inner(planner_input)
            times.append(time.perf_counter() - t)
            return out

        planner.compute_trajectory = timed
        run_episode(
            sc,
            ds.map_file(sc.map.map_id, ".net.xml.gz"),
            planner,
            EpisodeConfig(step_budget_s=30.0, max_steps=args.steps),
        )
        t = 1000 * np.array(times)
        print(
            f"{name}: median {np.median(t):.0f} ms, p90 {np.quantile(t, 0.9):.0f} ms, max {t.max():.0f} ms",
            flush=True,
        )


if __name__ == "__main__":
    main()
