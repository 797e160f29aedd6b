"""How steady are a learned planner's plans in closed loop? For each scenario id: the score, how far
the ego is after 0.1 s from the first pose of the plan it was given (tracking), how far two
consecutive plans' poses at 2 s lie apart (plan jumps) and how often the most confident mode
changes.

    python scripts/plan_stability.py --data DIR --checkpoint RUN ID [ID ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from int2planner.metrics.closed_loop import score_episode
from int2planner.planners.base import Planner, PlannerInitialization, PlannerInput, Trajectory
from int2planner.planners.registry import make_planner
from int2planner.simulation.episode import EpisodeConfig, run_episode
from int2planner.store import Dataset


class _Recording(Planner):
    def __init__(self, inner) -> None:
        self.inner, self.name, self.needs_route = inner, inner.name, inner.needs_route
        self.plans: list[np.ndarray] = []
        self.best: list[int] = []

    def initialize(self, initialization: PlannerInitialization) -> None:
        self.inner.initialize(initialization)

    def compute_trajectory(self, planner_input: PlannerInput) -> Trajectory:
        traj = self.inner.compute_trajectory(planner_input)
        self.plans.append(traj.poses.copy())
        self.best.append(int(self.inner.last.best))
        return traj


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("ids", nargs="+")
    args = ap.parse_args()
    ds = Dataset(args.data)
    for sid in args.ids:
        sc = ds.get(sid)
        rec = _Recording(make_planner("int2planner", args.checkpoint))
        res = run_episode(
            sc, ds.map_file(sc.map.map_id, ".net.xml.gz"), rec, EpisodeConfig(step_budget_s=30.0)
        )
        s = score_episode(res.log)
        ego, p = res.log.ego, rec.plans
        trk = [float(np.linalg.norm(ego[k + 1, :2] - p[k][0, :2])) for k in range(len(p) - 1)]
        jump = [float(np.linalg.norm(p[k + 1][19, :2] - p[k][20, :2])) for k in range(len(p) - 1)]
        switches = sum(a != b for a, b in zip(rec.best, rec.best[1:]))
        print(
            f"{sid}: score {s.score:.3f}, corner outside {s.details.get('max_corner_outside_m', 0):.2f} m; "
            f"tracking after 0.1 s median {np.median(trk):.3f} / max {max(trk):.3f} m; "
            f"plan jump at 2 s median {np.median(jump):.2f} / max {max(jump):.2f} m; "
            f"mode switches {switches} in {len(rec.best)} steps"
        )


if __name__ == "__main__":
    main()
