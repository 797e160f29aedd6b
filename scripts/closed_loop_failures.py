"""Why does the learned planner fail a closed-loop scenario? Three measurements
(docs/closed_loop.md, section 5):

- ``starts DATA``: open loop, windows where the logged ego stands (< 0.2 m/s) and then drives
  at least 10 m within 8 s: the logged displacement after 1, 2, 3 and 8 s against the plan's.
- ``stuck DATA ID ...``: closed loop (non-reactive), every second of the episode: the ego's
  speed, the plan's mean speed over its first 1 s and 3 s (the tracker's fit) and its
  displacement after 3 s and 8 s. A plan whose first second stands is held by the tracker.
- ``offroad DATA ID ...``: closed loop, the first frame with an ego corner >= 0.3 m outside
  the drivable area; how far outside the plan made 1 s earlier puts the ego box (first 3 s of
  it) and how far the ego was from that plan's 1 s pose: a planning or a tracking failure?

    python scripts/closed_loop_failures.py starts runs/data/grid_s7_eval [--checkpoint RUN]
    python scripts/closed_loop_failures.py stuck runs/data/cl_grid_s9 ID [ID ...] [--checkpoint RUN]
    python scripts/closed_loop_failures.py offroad runs/data/cl_grid_s9 ID [ID ...] [--checkpoint RUN]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from int2planner.dynamics import fit_reference
from int2planner.geometry import box_corners
from int2planner.metrics.closed_loop.context import EpisodeContext
from int2planner.planners.base import Planner, PlannerInitialization, planner_input_from_scenario
from int2planner.planners.registry import make_planner
from int2planner.scenario.types import AgentState
from int2planner.simulation.episode import EpisodeConfig, run_episode
from int2planner.store import Dataset


class _Recorder(Planner):
    """Wraps a planner; keeps every plan's poses and the input ego speed."""

    def __init__(self, inner: Planner):
        self.inner = inner
        self.name, self.needs_route = inner.name, inner.needs_route
        self.needs_oracle = getattr(inner, "needs_oracle", False)
        self.plans: list[np.ndarray] = []
        self.speeds: list[float] = []

    def initialize(self, initialization: PlannerInitialization) -> None:
        self.inner.initialize(initialization)

    def compute_trajectory(self, planner_input):
        s = planner_input.history.states[planner_input.ego_index, -1]
        self.speeds.append(float(np.hypot(s[AgentState.VX], s[AgentState.VY])))
        traj = self.inner.compute_trajectory(planner_input)
        self.plans.append(traj.poses.copy())
        return traj


def _episode(ds: Dataset, sid: str, planner: Planner):
    sc = ds.get(sid)
    rec = _Recorder(planner)
    res = run_episode(sc, ds.map_file(sc.map.map_id, ".net.xml.gz"), rec, EpisodeConfig(step_budget_s=30.0))
    return sc, rec, res


def starts(ds: Dataset, planner: Planner, limit: int) -> None:
    rows = []
    for sc in ds:
        e, c = sc.agents.states[sc.ego_index], sc.current_index
        if np.hypot(e[c, AgentState.VX], e[c, AgentState.VY]) > 0.2:
            continue
        d = np.linalg.norm(e[c + 1 :, :2] - e[c, :2], axis=1)
        if len(d) < 80 or d[79] < 10:
            continue
        planner.initialize(PlannerInitialization(map=sc.map, route=sc.route))
        poses = planner.compute_trajectory(planner_input_from_scenario(sc, c)).poses
        dp = np.linalg.norm(poses[:, :2] - e[c, :2], axis=1)
        rows.append([d[9], d[19], d[29], d[79], dp[9], dp[19], dp[29], dp[79]])
        if len(rows) >= limit:
            break
    r = np.array(rows)
    print(f"{len(r)} standing-then-going windows; displacement after 1, 2, 3, 8 s [m]:")
    print("  logged:", r[:, :4].mean(0).round(2), " median after 1 s", round(float(np.median(r[:, 0])), 2))
    print("  plan:  ", r[:, 4:].mean(0).round(2), " median after 1 s", round(float(np.median(r[:, 4])), 2))


def stuck(ds: Dataset, planner: Planner, ids: list[str]) -> None:
    for sid in ids:
        _, rec, _ = _episode(ds, sid, planner)
        print(sid)
        for j in range(0, len(rec.plans), 10):
            poses = rec.plans[j]
            v = fit_reference(poses[None]).speed[0]
            d = np.linalg.norm(poses[:, :2] - poses[0, :2], axis=1)
            print(
                f"  t={j / 10:4.1f} s  ego {rec.speeds[j]:5.2f} m/s  plan mean speed 1 s {v[:10].mean():5.2f}"
                f" 3 s {v[:30].mean():5.2f} m/s  displacement 3 s {d[29]:5.2f} m  8 s {d[-1]:5.2f} m"
            )


def offroad(ds: Dataset, planner: Planner, ids: list[str]) -> None:
    for sid in ids:
        _, rec, res = _episode(ds, sid, planner)
        log = res.log
        ctx = EpisodeContext(log)
        out = ctx.geom.distance_outside(ctx.ego_corners).reshape(len(log.ego), -1).max(1)
        if not np.any(out >= 0.3):
            print(f"{sid}: stays on the drivable area")
            continue
        f = int(np.argmax(out >= 0.3))
        j = max(f - 10, 0)
        plan = rec.plans[j][:30]
        corners = box_corners(plan[:, :2], plan[:, 2], log.ego_length, log.ego_width)
        plan_out = float(np.max(ctx.geom.distance_outside(corners)))
        dev = float(np.linalg.norm(log.ego[j + 10, :2] - rec.plans[j][9, :2]))
        print(
            f"{sid}: first off at {f / 10:.1f} s ({out.max():.2f} m at most); the plan of 1 s before "
            f"puts the ego {plan_out:.2f} m outside within 3 s; ego {dev:.2f} m from that plan's 1 s pose"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("what", choices=["starts", "stuck", "offroad"])
    ap.add_argument("data", type=Path)
    ap.add_argument("ids", nargs="*")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--planner", default="int2planner")
    ap.add_argument("--limit", type=int, default=40, help="starts: windows to use")
    args = ap.parse_args()
    ds = Dataset(args.data)
    planner = make_planner(args.planner, args.checkpoint)
    if args.what == "starts":
        starts(ds, planner, args.limit)
    elif args.what == "stuck":
        stuck(ds, planner, args.ids)
    else:
        offroad(ds, planner, args.ids)


if __name__ == "__main__":
    main()
