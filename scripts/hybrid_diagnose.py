"""What Int2Planner*'s post-processing did in closed-loop episodes (docs/hybrid.md).

For each scenario: the metrics, which comfort signals failed and their extremes, and every
second of the episode the ego's speed, the chosen candidate (model mode, confidence), whether
a bound (a predicted agent or a red light) capped the plan, the first predicted collision and
how far the plan moved in 3 s, against the learned plan's own 3 s displacement.

    python scripts/hybrid_diagnose.py runs/data/cl_grid_s9 ID [ID ...] [--checkpoint RUN]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from int2planner.metrics.closed_loop.comfort import comfort_signals, within_bounds
from int2planner.metrics.closed_loop.context import EpisodeContext
from int2planner.metrics.closed_loop.score import score_episode
from int2planner.planners.base import Planner, PlannerInitialization
from int2planner.planners.int2planner_hybrid import Int2PlannerHybrid
from int2planner.planners.registry import make_planner
from int2planner.scenario.types import AgentState
from int2planner.simulation.episode import EpisodeConfig, run_episode
from int2planner.store import Dataset


class _Recorder(Planner):
    """Wraps the hybrid planner; keeps one line of what it decided per step."""

    def __init__(self, inner: Int2PlannerHybrid):
        self.inner = inner
        self.name, self.needs_route = inner.name, inner.needs_route
        self.rows: list[str] = []

    def initialize(self, initialization: PlannerInitialization) -> None:
        self.inner.initialize(initialization)

    def compute_trajectory(self, planner_input):
        s = planner_input.history.states[planner_input.ego_index, -1]
        v = float(np.hypot(s[AgentState.VX], s[AgentState.VY]))
        traj = self.inner.compute_trajectory(planner_input)
        out = self.inner.last_outputs
        c = self.inner.last_candidates[self.inner.last_choice]
        assert out is not None
        learned = float(np.linalg.norm(out.plans[c.mode][29] - s[:2]))
        post = float(np.linalg.norm(traj.poses[29, :2] - s[:2]))
        self.rows.append(
            f"ego {v:5.2f} m/s  mode {c.mode:2d} ({c.confidence:.2f})  "
            f"at a bound {int(c.capped.sum()):2d} steps  "
            f"first hit {c.first_collision_s:4.1f} s  inside {int(c.inside)}  it {c.iterations}  "
            f"3 s: learned {learned:5.2f} m, post-processed {post:5.2f} m"
        )
        return traj


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("ids", nargs="+")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--every", type=int, default=10, help="print every N-th step")
    args = ap.parse_args()
    ds = Dataset(args.data)
    planner = make_planner("int2planner_hybrid", args.checkpoint)
    assert isinstance(planner, Int2PlannerHybrid)
    for sid in args.ids:
        sc = ds.get(sid)
        rec = _Recorder(planner)
        res = run_episode(
            sc, ds.map_file(sc.map.map_id, ".net.xml.gz"), rec, EpisodeConfig(step_budget_s=30.0)
        )
        ctx = EpisodeContext(res.log)
        sig = comfort_signals(ctx)
        ok = within_bounds(sig)
        bad = {
            k: (round(float(sig[k].min()), 2), round(float(sig[k].max()), 2)) for k, v in ok.items() if not v
        }
        score = score_episode(res.log)
        print(
            sid,
            f"score {score.score:.3f}",
            {k: round(float(v), 3) for k, v in score.metrics.items() if v < 1},
        )
        print("  comfort failed:", bad or "none")
        for j in range(0, len(rec.rows), args.every):
            print(f"  t={j / 10:4.1f} s  {rec.rows[j]}")


if __name__ == "__main__":
    main()
