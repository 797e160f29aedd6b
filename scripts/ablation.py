"""The paper's ablations (Tables 2-6), trained and evaluated the same way on this machine.

Each variant is the same preset with one set of switches, trained with ``int2planner train`` for
the same number of steps on the same data with the same seed, then evaluated open-loop with
``int2planner evaluate`` on the same held-out dataset (another SUMO seed). ``--workers 2`` trains
two variants at once, one thread each (small models use two cores better that way).
With ``--closed-loop-data`` each variant is also simulated closed loop (non-reactive and reactive,
the first ``--closed-loop-limit`` scenarios), as the paper's ablations are scored. Variants with a
result are skipped, so an interrupted run resumes; a killed training resumes from its last
checkpoint; a later call with ``--closed-loop-data`` only simulates. Writes
``OUT/ablation.json`` and the Markdown table ``OUT/ablation.md``.

Usage::

    python scripts/ablation.py --data TRAIN_DIR --eval-data EVAL_DIR --out runs/ablation \
        [--preset cpu] [--max-steps 1500] [--workers 2] [--variants all] \
        [--closed-loop-data CL_DIR --closed-loop-limit 30]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Variant:
    name: str
    ego_intention: str = "route_all"
    prediction: bool = True
    iterations: int | None = None  # None: the preset's K
    route_embedding: bool = True
    seed: int = 0

    def flags(self) -> list[str]:
        out = ["--ego-intention", self.ego_intention, "--seed", str(self.seed)]
        if not self.prediction:
            out.append("--no-prediction")
        if self.iterations is not None:
            out += ["--iterations", str(self.iterations)]
        if not self.route_embedding:
            out.append("--no-route-embedding")
        return out


VARIANTS = [  # in the order they run: the paper's main claims first
    # K defaults to the preset's (3 for ``cpu``), so "route_all" is also the K=3 row.
    Variant("route_all"),
    Variant("cluster", ego_intention="cluster"),
    Variant("route_primary", ego_intention="route_primary"),
    Variant("route_all / no prediction", prediction=False),
    Variant("route_all / K=1", iterations=1),
    Variant("route_all / K=6", iterations=6),
    Variant("route_all / seed 1", seed=1),  # the same run with another seed: the noise floor
    Variant("route_all / no RE", route_embedding=False),
    Variant("route_all / K=2", iterations=2),
    Variant("cluster / no RE", ego_intention="cluster", route_embedding=False),
    Variant("cluster / no prediction", ego_intention="cluster", prediction=False),
    Variant("route_primary / no prediction", ego_intention="route_primary", prediction=False),
]


def _slug(name: str) -> str:
    return name.replace(" / ", "__").replace("=", "").replace(" ", "_")


_LOCK = threading.Lock()
METRICS = ("scenarios", "plan_ade", "plan_fde", "miss_rate", "ols", "pred_minade6", "pred_minfde6")


def run(cmd: list[str], log: Path, env: dict[str, str]) -> None:
    with _LOCK:
        print("+", " ".join(cmd), f"> {log}", flush=True)
    with log.open("a") as f:
        subprocess.run(cmd, check=True, stdout=f, stderr=subprocess.STDOUT, env=env)


CL_KEYS = {"nonreactive": "nr_cl", "reactive": "r_cl"}


def settings_of(args: argparse.Namespace) -> dict:
    """What makes rows comparable: recorded in each row, checked when ``--out`` is reused."""
    keys = ("preset", "max_steps", "batch_size", "lr", "lr_schedule", "warmup_steps")
    return {k: getattr(args, k) for k in keys} | {"data": str(args.data), "eval_data": str(args.eval_data)}


def run_variant(v: Variant, args: argparse.Namespace, threads: int, row: dict | None, save) -> None:
    """Train and evaluate one variant (unless ``row`` has that already), then simulate it closed
    loop in the ``--closed-loop-modes`` it has no score for; ``save(row)`` after each stage."""
    exe = [sys.executable, "-m", "int2planner.cli"]
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    run_dir = args.out / _slug(v.name)
    run_dir.mkdir(parents=True, exist_ok=True)
    log = run_dir / "ablation.log"
    row = dict(row or {})
    if "plan_ade" not in row:
        t = time.perf_counter()
        train = [*exe, "train", "--data", str(args.data), "--out", str(run_dir), "--preset", args.preset]
        train += ["--max-steps", str(args.max_steps), "--batch-size", str(args.batch_size)]
        train += ["--lr", str(args.lr), "--lr-schedule", args.lr_schedule]
        train += ["--warmup-steps", str(args.warmup_steps), "--num-workers", "1"]
        train += ["--val-every", str(args.max_steps), "--val-batches", "20", "--checkpoint-every", "250"]
        train += ["--precision", "bf16-mixed", "--quiet", *v.flags()]
        run(train, log, env)
        train_s = time.perf_counter() - t  # of this invocation (a resumed run: its last part)
        eval_json = run_dir / "eval.json"
        evaluate = [*exe, "evaluate", "--data", str(args.eval_data), "--planner", "int2planner"]
        evaluate += ["--checkpoint", str(run_dir), "--out", str(eval_json), "--quiet"]
        run(evaluate, log, env)
        ev = json.loads(eval_json.read_text())
        row.update({"flags": v.flags(), "settings": settings_of(args), "train_s": round(train_s, 1)})
        row.update({k: ev[k] for k in METRICS})
        save(row)
    for mode in args.closed_loop_modes if args.closed_loop_data else ():
        if CL_KEYS[mode] in row:
            continue
        sim_json = run_dir / f"sim_{mode}.json"
        sim = [*exe, "simulate", "--data", str(args.closed_loop_data), "--planner", "int2planner"]
        sim += ["--checkpoint", str(run_dir), "--mode", mode, "--out", str(sim_json), "--quiet"]
        sim += ["--limit", str(args.closed_loop_limit), "--step-budget-s", str(args.step_budget_s)]
        run(sim, log, env)
        res = json.loads(sim_json.read_text())
        row[CL_KEYS[mode]] = res["score"]
        row[f"{CL_KEYS[mode]}_scenarios"] = res["scenarios"]
        row[f"{CL_KEYS[mode]}_failed"] = len(res["failed"])
        save(row)


def write_table(results: dict, out: Path) -> str:
    cl = [k for k in CL_KEYS.values() if any(k in r for r in results.values())]
    cl_head = {"nr_cl": "NR-CL", "r_cl": "R-CL"}
    rows = [
        "| variant | plan ADE [m] | plan FDE [m] | miss rate | OLS | pred minADE6 [m] | "
        "pred minFDE6 [m] | " + "".join(f"{cl_head[k]} | " for k in cl) + "train [s] |",
        "|---|---|---|---|---|---|---|" + "---|" * len(cl) + "---|",
    ]

    def fmt(x: float | None) -> str:
        return "-" if x is None else f"{x:.3f}"

    order = [v.name for v in VARIANTS]
    for name in sorted(results, key=lambda n: order.index(n) if n in order else len(order)):
        r = results[name]
        rows.append(
            f"| {name} | {fmt(r['plan_ade'])} | {fmt(r['plan_fde'])} | {fmt(r['miss_rate'])} | "
            f"{fmt(r['ols'])} | {fmt(r['pred_minade6'])} | {fmt(r['pred_minfde6'])} | "
            + "".join(f"{fmt(r.get(k))} | " for k in cl)
            + f"{r['train_s']:.0f} |"
        )
    table = "\n".join(rows) + "\n"
    (out / "ablation.md").write_text(table)
    return table


LAYER_VARIANT = "route_all / K=6"
LAYERS = (1, 2, 3, 6)


def layer_table(args: argparse.Namespace, threads: int) -> str:
    """The paper's "output of the k-th layer": the K = 6 model evaluated at iterations 1, 2, 3, 6
    (resumable through ``OUT/layers.json``); returns its Markdown table."""
    path = args.out / "layers.json"
    layers = json.loads(path.read_text()) if path.exists() else {}
    run_dir = args.out / _slug(LAYER_VARIANT)
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    for k in LAYERS:
        if str(k) in layers:
            continue
        out = run_dir / f"eval_iteration{k}.json"
        cmd = [sys.executable, "-m", "int2planner.cli", "evaluate", "--data", str(args.eval_data)]
        cmd += ["--planner", "int2planner", "--checkpoint", str(run_dir), "--iteration", str(k)]
        run([*cmd, "--out", str(out), "--quiet"], run_dir / "ablation.log", env)
        ev = json.loads(out.read_text())
        layers[str(k)] = {m: ev[m] for m in METRICS}
        path.write_text(json.dumps(layers, indent=1))
    rows = [
        f"| output of iteration k ({LAYER_VARIANT}) | plan ADE [m] | plan FDE [m] | miss rate | OLS | "
        "pred minADE6 [m] |",
        "|---|---|---|---|---|---|",
    ]
    for k in LAYERS:
        r = layers[str(k)]
        rows.append(
            f"| k={k} | {r['plan_ade']:.3f} | {r['plan_fde']:.3f} | {r['miss_rate']:.3f} | {r['ols']:.3f} | "
            f"{r['pred_minade6']:.3f} |"
        )
    return "\n".join(rows) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, required=True, help="training dataset")
    ap.add_argument("--eval-data", type=Path, required=True, help="held-out dataset (another seed)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--max-steps", type=int, default=1500)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--lr-schedule", default="cosine", choices=["constant", "cosine"])
    ap.add_argument("--warmup-steps", type=int, default=100)
    ap.add_argument("--workers", type=int, default=2, help="variants trained at once")
    ap.add_argument("--variants", default="all", help="comma-separated variant names, or all")
    ap.add_argument("--closed-loop-data", type=Path, default=None, help="15 s scenarios to simulate")
    ap.add_argument("--closed-loop-limit", type=int, default=30, help="first N scenarios simulated")
    ap.add_argument(
        "--closed-loop-modes",
        type=lambda t: [m for m in t.split(",") if m],
        default=["nonreactive", "reactive"],
        help="comma-separated: nonreactive, reactive",
    )
    ap.add_argument("--step-budget-s", type=float, default=5.0, help="per planner step (shared CPU)")
    args = ap.parse_args()
    known = {v.name for v in VARIANTS}
    wanted = [n.strip() for n in args.variants.split(",")] if args.variants != "all" else sorted(known)
    unknown = [n for n in wanted if n not in known]
    if unknown:  # ap.error: one line, exit 2
        ap.error(f"--variants: unknown {unknown}; valid: {', '.join(v.name for v in VARIANTS)}")
    bad_modes = [m for m in args.closed_loop_modes if m not in CL_KEYS]
    if bad_modes:
        ap.error(f"--closed-loop-modes: unknown {bad_modes}; valid: {', '.join(CL_KEYS)}")
    for flag, path in (
        ("--data", args.data),
        ("--eval-data", args.eval_data),
        ("--closed-loop-data", args.closed_loop_data),
    ):
        if path is not None and not (path / "manifest.json").is_file():
            ap.error(f"{flag} {path}: not a dataset folder (no manifest.json)")
    args.out.mkdir(parents=True, exist_ok=True)
    results_path = args.out / "ablation.json"
    results = json.loads(results_path.read_text()) if results_path.exists() else {}
    mine = settings_of(args)
    other = [n for n, r in results.items() if n in wanted and r.get("settings") != mine]
    if other:
        ap.error(f"--out {args.out}: rows {other} were made with other settings; use a new --out")
    cl_wanted = [CL_KEYS[m] for m in args.closed_loop_modes] if args.closed_loop_data else []
    todo = [
        v
        for v in VARIANTS
        if v.name in wanted and (v.name not in results or any(k not in results[v.name] for k in cl_wanted))
    ]
    threads = max(1, (os.cpu_count() or 1) // max(1, args.workers))

    def job(v: Variant) -> int:
        def save(row: dict) -> None:
            with _LOCK:
                results[v.name] = row
                tmp = results_path.with_suffix(".tmp")
                tmp.write_text(json.dumps(results, indent=1))
                tmp.replace(results_path)
                cl = "".join(f", {k} {row[k]:.3f}" for k in CL_KEYS.values() if k in row)
                print(f"{v.name}: plan ADE {row['plan_ade']:.3f} m, OLS {row['ols']:.3f}{cl}", flush=True)

        try:
            run_variant(v, args, threads, results.get(v.name), save)
        except subprocess.CalledProcessError as e:
            log = args.out / _slug(v.name) / "ablation.log"
            print(f"error: variant {v.name!r} failed (exit {e.returncode}); see {log}", file=sys.stderr)
            return e.returncode
        return 0

    with ThreadPoolExecutor(max_workers=max(1, args.workers)) as pool:
        futures = [pool.submit(job, v) for v in todo]
        for f in futures:
            if rc := f.result():  # stop at the first failure: pending variants never start
                pool.shutdown(wait=True, cancel_futures=True)
                sys.exit(rc)
    table = write_table(results, args.out)
    if LAYER_VARIANT in results:
        table += "\n" + layer_table(args, threads)
        (args.out / "ablation.md").write_text(table)
    print(table)


if __name__ == "__main__":
    main()
