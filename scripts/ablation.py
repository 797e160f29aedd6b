"""The paper's ablations (Table 4 and the private-data table), trained and evaluated the same way.

Each variant is the same preset with one set of switches, trained with ``int2planner train`` for
the same number of steps on the same data, then evaluated open-loop with ``int2planner evaluate``
on the same held-out dataset. Variants that already have a result are skipped, so an interrupted
run resumes. Writes ``OUT/ablation.json`` and a Markdown table ``OUT/ablation.md``.

Usage::

    python scripts/ablation.py --data TRAIN_DIR --eval-data EVAL_DIR --out runs/ablation \
        [--preset cpu] [--max-steps 600] [--variants all]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Variant:
    name: str
    ego_intention: str = "route_all"
    prediction: bool = True
    iterations: int | None = None  # None: the preset's K
    route_embedding: bool = True

    def flags(self) -> list[str]:
        out = ["--ego-intention", self.ego_intention]
        if not self.prediction:
            out.append("--no-prediction")
        if self.iterations is not None:
            out += ["--iterations", str(self.iterations)]
        if not self.route_embedding:
            out.append("--no-route-embedding")
        return out


VARIANTS = [
    Variant("cluster", ego_intention="cluster"),
    Variant("route_primary", ego_intention="route_primary"),
    Variant("route_all"),
    Variant("cluster / no prediction", ego_intention="cluster", prediction=False),
    Variant("route_primary / no prediction", ego_intention="route_primary", prediction=False),
    Variant("route_all / no prediction", prediction=False),
    Variant("route_all / K=1", iterations=1),
    Variant("route_all / K=2", iterations=2),
    Variant("route_all / K=6", iterations=6),
]


def _slug(name: str) -> str:
    return name.replace(" / ", "__").replace("=", "").replace(" ", "_")


def run(cmd: list[str]) -> None:
    print("+", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, required=True, help="training dataset")
    ap.add_argument("--eval-data", type=Path, required=True, help="held-out dataset (another seed)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--max-steps", type=int, default=600)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--variants", default="all", help="comma-separated variant names, or all")
    args = ap.parse_args()
    exe = [sys.executable, "-m", "int2planner.cli"]
    wanted = args.variants.split(",")
    chosen = VARIANTS if args.variants == "all" else [v for v in VARIANTS if v.name in wanted]
    args.out.mkdir(parents=True, exist_ok=True)
    results_path = args.out / "ablation.json"
    results = json.loads(results_path.read_text()) if results_path.exists() else {}
    for v in chosen:
        if v.name in results:
            continue
        run_dir = args.out / _slug(v.name)
        t = time.perf_counter()
        run(
            [
                *exe,
                "train",
                "--data",
                str(args.data),
                "--out",
                str(run_dir),
                "--preset",
                args.preset,
                "--max-steps",
                str(args.max_steps),
                "--batch-size",
                str(args.batch_size),
                "--lr",
                str(args.lr),
                "--num-workers",
                "1",
                "--val-every",
                str(args.max_steps),
                "--val-batches",
                "10",
                "--checkpoint-every",
                "200",
                "--precision",
                "bf16-mixed",
                "--quiet",
                *v.flags(),
            ]
        )
        train_s = time.perf_counter() - t
        eval_json = run_dir / "eval.json"
        run(
            [
                *exe,
                "evaluate",
                "--data",
                str(args.eval_data),
                "--planner",
                "int2planner",
                "--checkpoint",
                str(run_dir),
                "--out",
                str(eval_json),
                "--quiet",
            ]
        )
        ev = json.loads(eval_json.read_text())
        results[v.name] = {
            "flags": v.flags(),
            "train_s": round(train_s, 1),
            **{
                k: ev[k]
                for k in (
                    "scenarios",
                    "plan_ade",
                    "plan_fde",
                    "miss_rate",
                    "ols",
                    "pred_minade6",
                    "pred_minfde6",
                )
            },
        }
        results_path.write_text(json.dumps(results, indent=1))
    rows = [
        "| variant | plan ADE [m] | plan FDE [m] | miss rate | OLS | pred minADE6 [m] | train [s] |",
        "|---|---|---|---|---|---|---|",
    ]

    def fmt(x: float | None) -> str:
        return "-" if x is None else f"{x:.3f}"

    for name, r in results.items():
        rows.append(
            f"| {name} | {fmt(r['plan_ade'])} | {fmt(r['plan_fde'])} | {fmt(r['miss_rate'])} | "
            f"{fmt(r['ols'])} | {fmt(r['pred_minade6'])} | {r['train_s']:.0f} |"
        )
    (args.out / "ablation.md").write_text("\n".join(rows) + "\n")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
