"""Why does a learned planner drive slower than the log? Measures, per closed-loop step, the ego's
speed, the speed of its plan (mean over the plan's first second, from the tracker's fit) and the
expert's speed at the same time, under input variants that isolate one cause each:

- ``closed``: the normal closed loop;
- ``logged_speed``: as closed, but the ego's present velocity in the planner's input is the
  logged one (positions and headings stay simulated): if the slowdown is the model feeding on
  its own speed, it disappears here;
- ``open``: open loop along the log (every input logged), the reference.

For each variant: the least-squares gain and offset of plan speed on input ego speed, the mean
(plan - expert) speed gap, and the ego's progress as a fraction of the expert's.

    python scripts/diagnose_closed_loop.py --data DIR [--checkpoint RUN] [--limit 10] --out FILE.json
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from int2planner.dynamics import fit_reference
from int2planner.planners.base import (
    Planner,
    PlannerInitialization,
    PlannerInput,
    Trajectory,
    planner_input_from_scenario,
)
from int2planner.planners.registry import make_planner
from int2planner.scenario.containers import AgentTracks
from int2planner.scenario.types import AgentState
from int2planner.simulation.episode import EpisodeConfig, run_episode
from int2planner.store import Dataset


def plan_speed(traj: Trajectory) -> float:
    """Mean speed [m/s] of a plan over its first second (the tracker's fitted profile)."""
    prof = fit_reference(traj.poses[None])
    return float(np.mean(prof.speed[0, :10]))


@dataclass
class Recorder(Planner):
    """Wraps a planner; records (time, input ego speed, plan speed); optionally replaces the
    ego's present velocity by the logged one."""

    inner: Planner
    expert: np.ndarray | None = None  # (T, S) logged ego states, rows = scenario steps
    logged_speed: bool = False
    rows: list[tuple[float, float, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.name = self.inner.name
        self.needs_route = self.inner.needs_route
        self.needs_oracle = self.inner.needs_oracle

    def initialize(self, initialization: PlannerInitialization) -> None:
        self.inner.initialize(initialization)

    def compute_trajectory(self, planner_input: PlannerInput) -> Trajectory:
        h, e = planner_input.history, planner_input.ego_index
        if self.logged_speed and self.expert is not None:
            k = round(planner_input.time_s / 0.1)
            st = h.states.copy()
            log = self.expert[k]
            v_log = float(np.hypot(log[AgentState.VX], log[AgentState.VY]))
            hd = st[e, -1, AgentState.HEADING]
            st[e, -1, AgentState.VX], st[e, -1, AgentState.VY] = v_log * np.cos(hd), v_log * np.sin(hd)
            h = AgentTracks(h.ids, h.types, h.length, h.width, st, h.valid)
            planner_input = replace(planner_input, history=h)
        s = h.states[e, -1]
        traj = self.inner.compute_trajectory(planner_input)
        self.rows.append(
            (planner_input.time_s, float(np.hypot(s[AgentState.VX], s[AgentState.VY])), plan_speed(traj))
        )
        return traj


def summarise(pooled: list[tuple[float, float, float, float]], progress: list[float]) -> dict:
    """Pooled rows (time, input ego speed, plan speed, expert speed) -> the summary."""
    r = np.array(pooled)
    ego, plan, ex = r[:, 1], r[:, 2], r[:, 3]
    gain, offset = np.linalg.lstsq(np.stack([ego, np.ones_like(ego)], 1), plan, rcond=None)[0]
    ok = np.isfinite(ex)
    return {
        "steps": len(r),
        "gain_plan_on_ego_speed": round(float(gain), 3),
        "offset_m_s": round(float(offset), 3),
        "mean_ego_speed": round(float(ego.mean()), 3),
        "mean_plan_speed": round(float(plan.mean()), 3),
        "mean_expert_speed": round(float(ex[ok].mean()), 3),
        "mean_plan_minus_ego": round(float((plan - ego).mean()), 3),
        "mean_plan_minus_expert": round(float((plan[ok] - ex[ok]).mean()), 3),
        "progress_ratio": round(float(np.mean(progress)), 3) if progress else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--planner", default="int2planner")
    ap.add_argument("--limit", type=int, default=10)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    ds = Dataset(args.data)
    scenarios = [s for _, s in zip(range(args.limit), ds)]
    out: dict[str, dict] = {}
    for variant in ("closed", "logged_speed", "open"):
        pooled: list[tuple[float, float, float, float]] = []
        progress: list[float] = []
        for sc in scenarios:
            exp = sc.agents.states[sc.ego_index]
            v_exp = np.hypot(exp[:, AgentState.VX], exp[:, AgentState.VY])
            rec = Recorder(
                make_planner(args.planner, args.checkpoint),
                expert=exp,
                logged_speed=variant == "logged_speed",
            )
            if variant == "open":
                rec.initialize(PlannerInitialization(map=sc.map, route=sc.route))
                for t0 in range(sc.current_index, sc.agents.num_steps - 10, 5):
                    rec.compute_trajectory(planner_input_from_scenario(sc, t0))
            else:
                net = ds.map_file(sc.map.map_id, ".net.xml.gz")
                res = run_episode(sc, net, rec, EpisodeConfig(step_budget_s=30.0))
                ego_prog = np.sum(np.linalg.norm(np.diff(res.log.ego[:, :2], axis=0), axis=1))
                exp_prog = np.sum(np.linalg.norm(np.diff(res.log.expert[:, :2], axis=0), axis=1))
                if exp_prog > 5.0:
                    progress.append(float(ego_prog / exp_prog))
            for t, e, p in rec.rows:  # expert: mean speed over the plan's first second
                k = round(t / 0.1)
                pooled.append(
                    (t, e, p, float(np.mean(v_exp[k + 1 : k + 11])) if k + 11 <= len(v_exp) else np.nan)
                )
        out[variant] = summarise(pooled, progress)
        print(variant, out[variant], flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"data": str(args.data), "checkpoint": args.checkpoint, **out}, indent=1))


if __name__ == "__main__":
    main()
