"""PDM-Closed against IDM on the same scenarios: closed-loop score side by side.

Runs ``int2planner simulate`` for both planners on the first LIMIT scenarios of DATA (results in
OUT/<dataset>_<planner>_<mode>.json, resumable: an interrupted run picks up where it stopped;
``--reuse`` skips a planner whose results file already exists), then prints the mean score
(NR-CLS in non-reactive mode, R-CLS in reactive mode), how many scenarios fail each metric, and
every scenario where PDM-Closed scores below IDM.

    python scripts/pdm_vs_idm.py runs/data/cl_krems_s203 20 nonreactive runs/pdm_vs_idm
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

PLANNERS = ("idm", "pdm_closed")
MULTIPLIERS = (
    "no_ego_at_fault_collisions",
    "drivable_area_compliance",
    "driving_direction_compliance",
    "ego_is_making_progress",
)
BINARY = ("time_to_collision_within_bound", "speed_limit_compliance", "ego_is_comfortable")
SHORT = {
    "no_ego_at_fault_collisions": "coll",
    "drivable_area_compliance": "drivable",
    "driving_direction_compliance": "direction",
    "ego_is_making_progress": "making_prog",
    "time_to_collision_within_bound": "ttc",
    "speed_limit_compliance": "speed",
    "ego_is_comfortable": "comfort",
}


def run(data: Path, limit: int, mode: str, out: Path, planner: str, args: argparse.Namespace) -> Path:
    spec = args.pdm if planner == "pdm_closed" else planner
    name = planner if spec == planner else f"{planner}-{args.tag or 'custom'}"
    path = out / f"{data.name}_{name}_{mode}.json"
    if args.reuse and path.exists():
        return path
    cli = Path(sys.executable).with_name("int2planner")
    cmd = [
        str(cli) if cli.exists() else "int2planner",
        "simulate",
        "--data", str(data),
        "--planner", spec,
        "--mode", mode,
        "--limit", str(limit),
        "--workers", str(args.workers),
        "--step-budget-s", str(args.step_budget_s),
        "--out", str(path),
        "--quiet",
    ]  # fmt: skip
    if args.save_episodes:
        cmd += ["--save-episodes", str(out / "episodes")]
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    print("$", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, env=env)
    return path


def failed(entry: dict) -> list[str]:
    """The metrics an entry fails (a multiplier or binary metric below 1)."""
    if "error" in entry:
        return ["error"]
    return [SHORT[m] for m in (*MULTIPLIERS, *BINARY) if entry.get(m) is not None and entry[m] < 1.0]


def score_of(entry: dict) -> float:
    """An entry's score; a failed run (error) scores 0, as in ``simulate``'s mean."""
    return 0.0 if "error" in entry else float(entry.get("score") or 0.0)


def compare(results: dict[str, dict], mode: str) -> str:
    """The comparison table (text)."""
    per = {p: {e["id"]: e for e in r["per_scenario"]} for p, r in results.items()}
    ids = [i for i in per["idm"] if i in per["pdm_closed"]]
    label = "NR-CLS" if mode == "nonreactive" else "R-CLS"
    lines = [
        f"{len(ids)} scenarios, {mode}",
        f"{'planner':<12} {label:>7}  "
        + " ".join(f"{SHORT[m]:>11}" for m in (*MULTIPLIERS, *BINARY))
        + "  errors",
    ]
    for p in PLANNERS:
        entries = [per[p][i] for i in ids]
        scores = [score_of(e) for e in entries]
        counts = [sum(SHORT[m] in failed(e) for e in entries) for m in (*MULTIPLIERS, *BINARY)]
        errors = sum("error" in e for e in entries)
        lines.append(
            f"{p:<12} {sum(scores) / max(len(scores), 1):7.3f}  "
            + " ".join(f"{c:>11d}" for c in counts)
            + f"  {errors:>6d}"
        )
    lines.append("(columns after the score: scenarios failing that metric)")
    worse = []
    for i in ids:
        a, b = per["idm"][i], per["pdm_closed"][i]
        sa, sb = score_of(a), score_of(b)
        if sb < sa - 1e-3:
            worse.append(f"  {i}: idm {sa:.3f} {failed(a)}  pdm {sb:.3f} {failed(b)}")
    lines.append(f"PDM below IDM on {len(worse)}:")
    lines.extend(worse)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", type=Path, help="dataset folder")
    ap.add_argument("limit", type=int, help="first N scenarios")
    ap.add_argument("mode", choices=["nonreactive", "reactive"])
    ap.add_argument("out", type=Path, help="results folder")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--step-budget-s", type=float, default=1.0, help="planner time budget per step")
    ap.add_argument("--pdm", default="pdm_closed", help="the PDM side's planner (a name or module:Class)")
    ap.add_argument("--tag", default="", help="results-file tag of a --pdm other than pdm_closed")
    ap.add_argument("--reuse", action="store_true", help="keep existing results files")
    ap.add_argument("--save-episodes", action="store_true", help="also save episodes to OUT/episodes")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    results = {}
    for p in PLANNERS:
        path = run(args.data, args.limit, args.mode, args.out, p, args)
        results[p] = json.loads(path.read_text())
    print(compare(results, args.mode))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
