"""The paper's Table 1 on our benchmark: OL, NR-CL, R-CL and Overall (their mean) on the val and
hard splits, per planner (docs/results.md, "Table 1").

    python scripts/table1.py --data runs/data/bench_mixed --val benchmarks/splits/val.json \
        --hard benchmarks/splits/hard.json --out runs/table1 [--planners ...] [--workers 2] \
        [--ray local] [--step-budget-s 1.0] [--budget-clock compute] [--splits val hard] \
        [--checkpoint RUN]

- closed loop: one ``int2planner simulate`` per planner and mode over the union of the splits'
  scenarios (the hard split is a subset of val, so each scenario is simulated once), results in
  OUT/<planner>_<mode>.json. ``simulate`` resumes from its sidecar, so a killed run continues
  where it stopped when the same command is run again; finished results are reused, and one
  that lacks scenarios of a split added later is resumed for those alone;
- open loop: ``evaluate``'s OLS of each planner on each split's scenarios at their present,
  OUT/<planner>_ol_<split>.json;
- the table, in OUT/table1.md and OUT/table1.json: every score is a mean over all the split's
  scenarios, failed ones (planner error, over budget, simulator crash) counted as 0, with the
  number that failed beside it, and per network type.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from int2planner.metrics.evaluate import evaluate_planner
from int2planner.planners.registry import LEARNED, make_planner
from int2planner.simulation.episode import EpisodeConfig
from int2planner.simulation.runner import PlannerSpec, SimulateConfig, mode_of, sidecar_path
from int2planner.simulation.splits import network_type, read_split
from int2planner.store import Dataset

PLANNERS = ("log_replay", "idm", "pdm_closed", "int2planner", "int2planner_hybrid")
MODES = ("nonreactive", "reactive")


def _settings(args: argparse.Namespace, planner: str, mode: str) -> dict[str, Any]:
    """The settings a result of this run has: ``simulate``'s own resume header."""
    config = SimulateConfig(
        data=args.data,
        planner=PlannerSpec(planner, args.checkpoint if planner in LEARNED else None),
        episode=EpisodeConfig(
            mode=mode_of(mode),
            max_steps=args.max_steps,
            step_budget_s=args.step_budget_s,
            budget_clock=args.budget_clock,
        ),
        threads=1,
    )
    return config.header()


def _reopen(out: Path, ids: list[str], settings: dict[str, Any]) -> None:
    """A finished result is reused only if it was made with ``settings``; one that lacks some of
    ``ids`` (a split was added) becomes the sidecar of a resumed ``simulate``: its scenarios are
    kept, only the missing ones are run."""
    result = json.loads(out.read_text())
    made = {k: result.get("settings", {}).get(k) for k in settings}
    made["budget_clock"] = made["budget_clock"] or "wall"  # results from before the setting existed
    if made != settings:
        diff = ", ".join(
            f"{k} {made[k]!r} (asked: {settings[k]!r})" for k in settings if made[k] != settings[k]
        )
        raise SystemExit(
            f"table1: {out} was made with other settings: {diff}; delete it or use another --out"
        )
    have = {e["id"] for e in result.get("per_scenario", [])} | {e["id"] for e in result.get("failed", [])}
    if set(ids) <= have:
        return
    side = sidecar_path(out)
    if side.exists():
        raise SystemExit(f"table1: both {out} and {side} exist; delete one")
    # simulate's resume header: the settings but how the work was spread (runtime kept)
    header = {k: v for k, v in result["settings"].items() if k not in ("workers", "ray", "episodes_dir")}
    header.setdefault("budget_clock", "wall")
    lines = [{"header": header}, *result.get("per_scenario", []), *result.get("failed", [])]
    tmp = side.with_name(side.name + ".tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in lines))
    tmp.replace(side)
    out.unlink()


def _simulate(args: argparse.Namespace, planner: str, mode: str, split: Path, out: Path) -> dict[str, Any]:
    if out.exists():
        _reopen(out, json.loads(split.read_text())["scenarios"], _settings(args, planner, mode))
    if not out.exists():
        cmd = [sys.executable, "-m", "int2planner.cli", "simulate", "--data", str(args.data)]
        cmd += ["--planner", planner, "--mode", mode, "--split", str(split), "--out", str(out), "--quiet"]
        cmd += [
            "--step-budget-s",
            str(args.step_budget_s),
            "--budget-clock",
            args.budget_clock,
            "--threads",
            "1",
            "--max-steps",
            str(args.max_steps),
        ]
        cmd += ["--ray", args.ray] if args.ray else ["--workers", str(args.workers)]
        if args.checkpoint and planner in LEARNED:
            cmd += ["--checkpoint", args.checkpoint]
        t0 = time.perf_counter()
        rc = subprocess.run(cmd).returncode
        if rc not in (0, 1):  # 1: every scenario failed, the result is still written
            raise SystemExit(f"table1: {' '.join(cmd)} exited {rc}")
        print(f"{planner} {mode}: {time.perf_counter() - t0:.0f} s", flush=True)
    return json.loads(out.read_text())


def _open_loop(ds: Dataset, planner: str, ids: list[str], out: Path, checkpoint: str | None) -> float:
    if not out.exists():
        made = make_planner(planner, checkpoint if planner in LEARNED else None)
        res = evaluate_planner((ds.get(i) for i in ids), made, planner, total=len(ids))
        out.write_text(json.dumps(res, indent=1))
    return float(json.loads(out.read_text())["ols"])


def _closed_loop(result: dict[str, Any], ids: list[str]) -> tuple[float, int, dict[str, float]]:
    """Mean score over ``ids`` (failed = 0), how many failed, and the mean per network type."""
    score = {e["id"]: float(e["score"]) for e in result.get("per_scenario", [])}
    failed = {e["id"] for e in result.get("failed", [])}
    missing = [i for i in ids if i not in score and i not in failed]
    if missing:
        raise SystemExit(
            f"table1: {len(missing)} scenarios of the split missing from a result, e.g. {missing[0]}"
        )
    vals = np.array([score.get(i, 0.0) for i in ids])
    groups: dict[str, list[float]] = {}
    for i, v in zip(ids, vals):
        groups.setdefault(network_type(i), []).append(float(v))
    return (
        float(vals.mean()),
        sum(i in failed for i in ids),
        {k: float(np.mean(v)) for k, v in groups.items()},
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--val", type=Path, required=True)
    ap.add_argument("--hard", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--planners", nargs="+", default=list(PLANNERS))
    ap.add_argument("--splits", nargs="+", default=["val", "hard"], choices=["val", "hard"])
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--ray", default=None)
    ap.add_argument("--step-budget-s", type=float, default=1.0)
    ap.add_argument("--budget-clock", default="compute", choices=["compute", "wall"], help="see `simulate`")
    ap.add_argument("--max-steps", type=int, default=150, help="planner steps per scenario (150 = 15 s)")
    ap.add_argument("--checkpoint", default=None, help="weights of the learned planners (default: bundled)")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    splits = {name: list(read_split(getattr(args, name))) for name in args.splits}
    union = sorted({i for ids in splits.values() for i in ids})
    union_file = args.out / "scenarios.json"
    union_file.write_text(json.dumps({"kind": "union", "data": str(args.data), "scenarios": union}))
    ds = Dataset(args.data)
    t_start = time.perf_counter()
    rows: dict[str, Any] = {}
    for planner in args.planners:
        cl = {
            m: _simulate(args, planner, m, union_file, args.out / f"{planner}_{m}.json") for m in args.modes
        }
        rows[planner] = {}
        for name, ids in splits.items():
            row: dict[str, Any] = {
                "OL": _open_loop(ds, planner, ids, args.out / f"{planner}_ol_{name}.json", args.checkpoint)
            }
            for m, key in (("nonreactive", "NR-CL"), ("reactive", "R-CL")):
                if m in cl:
                    row[key], row[f"{key} failed"], row[f"{key} by network"] = _closed_loop(cl[m], ids)
            parts = [row[k] for k in ("OL", "NR-CL", "R-CL") if k in row]
            row["Overall"] = float(np.mean(parts))
            row["scenarios"] = len(ids)
            rows[planner][name] = row
    wall = time.perf_counter() - t_start
    (args.out / "table1.json").write_text(json.dumps({"rows": rows, "wall_s": wall}, indent=1))
    lines = []
    for name in splits:
        lines += [f"**{name}** ({len(splits[name])} scenarios)", ""]
        lines += ["| planner | OL | NR-CL | R-CL | Overall | failed NR / R |", "|---|---|---|---|---|---|"]
        for planner in args.planners:
            r = rows[planner][name]
            fmt = [f"{r[k]:.4f}" if k in r else "-" for k in ("OL", "NR-CL", "R-CL", "Overall")]
            fails = " / ".join(str(r.get(f"{k} failed", "-")) for k in ("NR-CL", "R-CL"))
            lines.append(f"| {planner} | {' | '.join(fmt)} | {fails} |")
        lines.append("")
    (args.out / "table1.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
