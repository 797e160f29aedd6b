"""A perfect plan with jitter through the tracker: how far does the ego end up from the plan?

Closed loop on a straight road or a circle: every 0.1 s a fresh 8 s plan is made from where the
jitter-free plan is now, each point off by N(0, sigma) along the path, across it and in heading,
as a learned planner's points are. Reported: the largest distance [m] of the ego from the
jitter-free plan and the largest speed error [m/s] over 4 s, for the current tracker and,
with ``--old REV``, for the tracker of that git revision (``simulation/controller.py``).

    python scripts/tracker_jitter.py [--old 3b98210] [--seeds 5]
    python scripts/tracker_jitter.py --expert-fit DATA ID [ID ...]

``--expert-fit``: how far the fit moves the expert's own plans (the logged future from every
second step of the scenario), the largest distance [m] of a fitted position from the logged one.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _gitrev import module_at

from int2planner.dynamics import track as track_now

DT = 0.1
CASES = [  # name, speed [m/s], sigma along [m], across [m], heading [rad]
    ("standing, 0.25 m along", 0.0, 0.25, 0.0, 0.0),
    ("1 m/s, 0.25 m along", 1.0, 0.25, 0.0, 0.0),
    ("2 m/s, 0.25 m along", 2.0, 0.25, 0.0, 0.0),
    ("10 m/s, 5 cm across", 10.0, 0.0, 0.05, 0.0),
    ("10 m/s, 3 deg heading", 10.0, 0.0, 0.0, 0.05),
    ("15 m/s, 0.13 m all ways + 3 deg", 15.0, 0.13, 0.13, 0.05),
    ("20 m/s, 0.13 m all ways + 3 deg", 20.0, 0.13, 0.13, 0.05),
]


def _old_track(rev: str):
    """``track`` of the tracker at git revision ``rev`` (before the dynamics/ refactor)."""
    return module_at(rev, "src/int2planner/simulation/controller.py", "old_controller").track


def replanned(track, v: float, s_lon: float, s_lat: float, s_head: float, seed: int) -> tuple[float, float]:
    rng = np.random.default_rng(seed)
    state = np.array([[0.0, 0.0, 0.0, v, 0.0]])
    t = np.arange(1, 81) * DT
    err = dv = 0.0
    for k in range(40):
        x = v * (k * DT + t) + rng.normal(0.0, s_lon, 80)
        ref = np.stack([x, rng.normal(0.0, s_lat, 80), rng.normal(0.0, s_head, 80)], -1)[None]
        state = track(state, ref, 1)[:, 0]
        err = max(err, float(np.hypot(state[0, 0] - v * (k + 1) * DT, state[0, 1])))
        dv = max(dv, abs(float(state[0, 3]) - v))
    return err, dv


def expert_fit(data: Path, ids: list[str]) -> None:
    from int2planner.dynamics import fit_reference
    from int2planner.scenario.types import AgentState as S
    from int2planner.store import Dataset

    ds = Dataset(data)
    for sid in ids:
        sc = ds.get(sid)
        e, c = sc.agents.states[sc.ego_index], sc.current_index
        worst = 0.0
        for k in range(c, e.shape[0] - 20, 10):
            plan = e[k + 1 : k + 81][:, [S.X, S.Y, S.HEADING]]
            fit = fit_reference(plan[None])
            worst = max(worst, float(np.linalg.norm(fit.xy[0] - plan[:, :2], axis=1).max()))
        print(f"{sid}: fitted expert plans within {worst:.3f} m of the logged positions")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", default=None, help="git revision of the tracker to compare with")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--expert-fit", nargs="+", default=None, metavar="DATA ID", help="dataset, then ids")
    args = ap.parse_args()
    if args.expert_fit:
        expert_fit(Path(args.expert_fit[0]), args.expert_fit[1:])
        return
    trackers = {"now": track_now}
    if args.old:
        trackers[f"at {args.old}"] = _old_track(args.old)
    head = " | ".join(f"{n}: max dist [m] / max speed err [m/s]" for n in trackers)
    print(f"| case | {head} |")
    print("|---|" + "---|" * len(trackers))
    for name, v, a, b, c in CASES:
        cells = []
        for tr in trackers.values():
            res = np.array([replanned(tr, v, a, b, c, s) for s in range(args.seeds)])
            cells.append(f"{res[:, 0].max():.2f} / {res[:, 1].max():.2f}")
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
