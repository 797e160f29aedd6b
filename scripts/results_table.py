"""Markdown tables from the JSON results of ``int2planner evaluate`` and ``int2planner simulate``.

Usage: python scripts/results_table.py runs/results > tables.md
Reads ``eval_<planner>.json`` and ``sim_<planner>_<mode>.json`` as written by scripts/reproduce.sh.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from int2planner.metrics.closed_loop.score import MetricName

PLANNERS = ["log_replay", "constant_velocity", "idm", "pdm_closed", "int2planner"]
SIM_METRICS = [str(m) for m in MetricName]  # the simulate JSON's metric keys, in score order
SHORT = {
    "no_ego_at_fault_collisions": "no at-fault coll.",
    "drivable_area_compliance": "drivable",
    "driving_direction_compliance": "direction",
    "ego_is_making_progress": "making progress",
    "ego_progress": "progress",
    "time_to_collision_within_bound": "TTC",
    "speed_limit_compliance": "speed limit",
    "ego_is_comfortable": "comfort",
}


def _f(x: float | None, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def open_loop(root: Path) -> list[str]:
    rows = [
        "| planner | scenarios | plan ADE [m] | plan FDE [m] | miss rate | OLS "
        "| pred minADE6 [m] | pred minFDE6 [m] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for p in PLANNERS:
        f = root / f"eval_{p}.json"
        if not f.exists():
            continue
        r = json.loads(f.read_text())
        rows.append(
            f"| {p} | {r['scenarios']} | {_f(r['plan_ade'])} | {_f(r['plan_fde'])} | {_f(r['miss_rate'])} | "
            f"{_f(r['ols'])} | {_f(r['pred_minade6'])} | {_f(r['pred_minfde6'])} |"
        )
    return rows


def closed_loop(root: Path) -> list[str]:
    head = "| planner | mode | score | " + " | ".join(SHORT[m] for m in SIM_METRICS) + " | failed | steps/s |"
    rows = [head, "|" + "---|" * (len(SIM_METRICS) + 5)]
    per_type: dict[str, dict[str, list[float]]] = {}
    for p in PLANNERS:
        for mode in ("nonreactive", "reactive"):
            f = root / f"sim_{p}_{mode}.json"
            if not f.exists():
                continue
            r = json.loads(f.read_text())
            cells = " | ".join(_f(r["metrics"][m]) for m in SIM_METRICS)
            rows.append(
                f"| {p} | {mode} | **{_f(r['score'])}** | {cells} | {len(r['failed'])} | "
                f"{_f(r['steps_per_s'], 0)} |"
            )
            for s in r["per_scenario"]:
                for t in s["types"] or ["(untagged)"]:
                    per_type.setdefault(t, {}).setdefault(f"{p}/{mode}", []).append(s["score"])
            for _ in r["failed"]:
                per_type.setdefault("(failed)", {}).setdefault(f"{p}/{mode}", []).append(0.0)
    cols = [
        f"{p}/{m}"
        for p in PLANNERS
        for m in ("nonreactive", "reactive")
        if (root / f"sim_{p}_{m}.json").exists()
    ]
    out = [
        *rows,
        "",
        "Score per scenario type (mean; n = scenarios of that type):",
        "",
        "| type | n | " + " | ".join(cols) + " |",
        "|" + "---|" * (len(cols) + 2),
    ]
    for t in sorted(per_type):
        n = max(len(v) for v in per_type[t].values())
        vals = [per_type[t].get(c) for c in cols]
        out.append(f"| {t} | {n} | " + " | ".join(_f(sum(v) / len(v)) if v else "-" for v in vals) + " |")
    return out


def closed_loop_common(root: Path) -> list[str]:
    """Every planner on the scenarios that all runs share (a run with ``--limit`` has fewer)."""
    runs = {}
    for p in PLANNERS:
        for mode in ("nonreactive", "reactive"):
            f = root / f"sim_{p}_{mode}.json"
            if f.exists():
                runs[(p, mode)] = json.loads(f.read_text())
    if not runs:
        return []
    ids = [{s["id"] for s in r["per_scenario"]} | {x["id"] for x in r["failed"]} for r in runs.values()]
    common = set.intersection(*ids)
    if all(len(i) == len(common) for i in ids):
        return []
    head = "| planner | mode | score | " + " | ".join(SHORT[m] for m in SIM_METRICS) + " |"
    rows = [
        f"The same {len(common)} scenarios for every planner:",
        "",
        head,
        "|" + "---|" * (len(SIM_METRICS) + 3),
    ]
    for (p, mode), r in runs.items():
        per = [s for s in r["per_scenario"] if s["id"] in common]
        n_failed = sum(1 for x in r["failed"] if x["id"] in common)
        n = len(per) + n_failed
        score = sum(s["score"] for s in per) / n
        cells = " | ".join(_f(sum(s[m] for s in per) / max(len(per), 1)) for m in SIM_METRICS)
        rows.append(f"| {p} | {mode} | **{_f(score)}** | {cells} |")
    return rows


def main() -> None:
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "runs/results")
    common = closed_loop_common(root)
    parts = ["### Open loop", "", *open_loop(root), "", "### Closed loop", "", *closed_loop(root)]
    if common:
        parts += ["", *common]
    print("\n".join(parts))


if __name__ == "__main__":
    main()
