"""The ``int2planner`` command line (the YAML/CLI edge; library code takes typed arguments).

Exit codes: 0 success, 2 bad input (one line naming the file or flag), 1 internal failure.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from int2planner.errors import InputError


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="int2planner")
def cli() -> None:
    """Int2Planner: intention-based multi-modal motion planning, with SUMO data and tooling."""


@cli.command()
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Dataset folder to write.")
@click.option(
    "--network",
    default="grid",
    show_default=True,
    help="grid, random, spider (generated from the seed) or a path to a SUMO .net.xml.",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--scenarios", type=int, default=200, show_default=True, help="Scenarios to write.")
@click.option(
    "--horizon-s",
    type=click.Choice(["8", "15"]),
    default="8",
    show_default=True,
    help="Future length: 8 s (training) or 15 s (closed loop, with SUMO restart states).",
)
@click.option("--workers", type=int, default=1, show_default=True, help="SUMO processes in parallel.")
@click.option("--grid-size", type=int, default=5, show_default=True, help="Junctions per side (grid).")
@click.option(
    "--warmup-s", type=float, default=90.0, show_default=True, help="Simulated time before recording."
)
@click.option("--record-s", type=float, default=120.0, show_default=True, help="Recorded time per SUMO run.")
@click.option(
    "--ego-types",
    default=None,
    help="Vehicle types the ego may be (comma-separated: car, bus, truck). "
    "Default: car for --horizon-s 15 (closed loop), all three for 8.",
)
@click.option("--overwrite", is_flag=True, help="Replace an existing dataset in --out.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def generate(
    out: Path,
    network: str,
    seed: int,
    scenarios: int,
    horizon_s: str,
    workers: int,
    grid_size: int,
    warmup_s: float,
    record_s: float,
    ego_types: str | None,
    overwrite: bool,
    quiet: bool,
) -> None:
    """Generate a scenario dataset with the SUMO traffic simulator."""
    from int2planner.sources.sumo.generate import GenerateConfig, generate_dataset

    config = GenerateConfig(
        network=network,
        seed=seed,
        scenarios=scenarios,
        horizon_s=int(horizon_s),
        workers=workers,
        grid_size=grid_size,
        warmup_s=warmup_s,
        record_s=record_s,
        ego_types=ego_types,
    )
    manifest = generate_dataset(config, out, overwrite=overwrite, progress=not quiet)
    click.echo(
        f"wrote {manifest['scenarios']} scenarios to {out} "
        f"({len(manifest['maps'])} map(s), {len(manifest['shards'])} shard(s))"
    )
    click.echo(_format_info(_info(out)))


@cli.command()
@click.argument("kind", type=click.Choice(["av2", "waymo", "scenarionet"]))
@click.argument("src", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Dataset folder to write.")
@click.option("--overwrite", is_flag=True, help="Replace an existing dataset in --out.")
def convert(kind: str, src: Path, out: Path, overwrite: bool) -> None:
    """Convert real driving logs (a file or a folder of many) into a scenario dataset."""
    from int2planner.sources.convert import convert_dataset

    report = convert_dataset(kind, src, out, overwrite=overwrite)
    skipped = f"; skipped {len(report.skipped)} (listed on stderr)" if report.skipped else ""
    click.echo(f"wrote {report.scenarios} scenarios from {report.converted} file(s) to {out}{skipped}")
    for path, reason in report.skipped:
        click.echo(f"skipped {path}: {reason}", err=True)


def _info(path: Path) -> dict:
    from int2planner.store import Dataset

    return Dataset(path, allow_incomplete=True).info()


def _format_info(info: dict) -> str:
    lines = [
        f"source: {info['source']}   format: {info['format_version']}   complete: {info['complete']}",
        f"scenarios: {info['scenarios']}   splits: {info['splits']}   maps: {info['maps']}",
        "types:",
    ]
    lines += [f"  {k:<58} {v}" for k, v in sorted(info["types"].items(), key=lambda kv: -kv[1])]
    return "\n".join(lines)


@cli.command()
@click.argument("sources", nargs=-1, type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Dataset folder to write.")
@click.option("--overwrite", is_flag=True, help="Replace an existing dataset in --out.")
def merge(sources: tuple[Path, ...], out: Path, overwrite: bool) -> None:
    """Merge datasets of one kind into one (e.g. several networks for training)."""
    from int2planner.store.merge import merge_datasets

    m = merge_datasets(list(sources), out, overwrite=overwrite)
    click.echo(f"merged {len(sources)} datasets: {m['scenarios']} scenarios {m['splits']} -> {out}")


@cli.command()
@click.argument("path", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def info(path: Path, as_json: bool) -> None:
    """What a dataset holds."""
    data = _info(path)
    click.echo(json.dumps(data, indent=1) if as_json else _format_info(data))


@cli.command()
@click.option("--data", type=click.Path(path_type=Path), required=True, help="Dataset folder.")
@click.option("--scenario", "scenario_id", required=True, help="Scenario id (see `info`).")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Image file (.png).")
@click.option(
    "--planner",
    "planner_name",
    default=None,
    help="Also draw this planner's plan at t0 (e.g. int2planner: the paper's Fig. 4, or idm).",
)
@click.option("--checkpoint", type=click.Path(path_type=Path), default=None, help="Learned planner weights.")
@click.option(
    "--radius", type=float, default=None, help="Fixed view half-width [m] (default: fit the ego and plans)."
)
def render(
    data: Path,
    scenario_id: str,
    out: Path,
    planner_name: str | None,
    checkpoint: Path | None,
    radius: float | None,
) -> None:
    """Draw a bird's-eye view of one scenario, with a planner's plans when --planner is given."""
    from int2planner.store import Dataset
    from int2planner.viz.render import render_scenario

    if out.suffix.lower() != ".png":
        raise InputError(f"--out {out}: only .png is supported")
    if radius is not None and not radius > 0:
        raise InputError(f"--radius {radius}: must be a positive number of metres")
    if checkpoint is not None and planner_name is None:
        raise InputError("--checkpoint: give --planner too")
    scenario = Dataset(data).get(scenario_id)
    plan = None
    if planner_name is not None:
        from int2planner.planners.registry import make_planner
        from int2planner.viz.plans import plan_scenario

        planner = make_planner(planner_name, checkpoint)
        try:
            plan = plan_scenario(planner, scenario, planner_name)
        except InputError:
            raise
        except Exception as e:
            if ":" not in planner_name:
                raise
            raise InputError(f"--planner {planner_name}: planning failed ({type(e).__name__}: {e})") from None
    try:
        summary = render_scenario(scenario, out, radius_m=radius, plan=plan)
    except OSError as e:
        raise InputError(f"--out {out}: cannot write ({e.strerror or e})") from None
    extra = ""
    if summary.plan_confidences:
        extra = " (plans " + ", ".join(f"{c:.2f}" for c in summary.plan_confidences) + ")"
    click.echo(f"wrote {out}{extra}")


@cli.command()
@click.option("--data", type=click.Path(path_type=Path), required=True, help="Dataset folder.")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Run folder (resumed).")
@click.option("--preset", default="cpu", show_default=True, help="Model preset: paper, cpu or tiny.")
@click.option("--max-steps", type=int, default=1000, show_default=True, help="Total optimizer steps.")
@click.option("--devices", type=int, default=1, show_default=True, help="Devices (DDP when > 1).")
@click.option("--batch-size", type=int, default=32, show_default=True)
@click.option("--lr", type=float, default=1e-4, show_default=True)
@click.option("--weight-decay", type=float, default=0.01, show_default=True)
@click.option(
    "--lr-schedule",
    type=click.Choice(["constant", "cosine"]),
    default="constant",
    show_default=True,
    help="constant (the paper's) or cosine: warm-up, then decay to 1% of --lr at --schedule-steps "
    "(default --max-steps). A resumed run must keep its optimizer flags.",
)
@click.option("--warmup-steps", type=int, default=0, show_default=True, help="Linear warm-up (cosine).")
@click.option(
    "--schedule-steps",
    type=int,
    default=None,
    help="Cosine length (default --max-steps), to train in stages.",
)
@click.option(
    "--ego-dropout",
    type=float,
    default=0.0,
    show_default=True,
    help="PlanTF's state dropout: probability of hiding the ego's history and speed in a sample.",
)
@click.option(
    "--state-perturbation",
    type=float,
    default=0.0,
    show_default=True,
    help="PlanTF's state perturbation: probability of moving a sample's ego off its logged pose "
    "(up to 1 m across and along, 0.15 rad), its target blending back to the log over 3 s.",
)
@click.option("--num-workers", type=int, default=1, show_default=True, help="Data loader processes.")
@click.option("--val-every", type=int, default=500, show_default=True, help="Validate every N steps.")
@click.option("--val-batches", type=int, default=20, show_default=True, help="Batches per validation.")
@click.option("--checkpoint-every", type=int, default=200, show_default=True, help="Checkpoint interval.")
@click.option(
    "--accelerator",
    default="auto",
    show_default=True,
    help="cpu, gpu or auto (Lightning's: a GPU when there is one, else the CPU).",
)
@click.option(
    "--precision",
    type=click.Choice(["auto", "32-true", "bf16-mixed"]),
    default="auto",
    show_default=True,
    help="bf16-mixed: bf16 linear layers; auto: bf16-mixed where the hardware runs bf16 natively "
    "(a CUDA GPU with bf16, a CPU with AMX or AVX512_BF16), else 32-true.",
)
@click.option("--intentions", type=click.Path(path_type=Path), default=None, help="Intention points file.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--ego-intention",
    type=click.Choice(["route_all", "route_primary", "cluster"]),
    default=None,
    help="Ablation: where the ego's intention points come from (default: the preset's, route_all).",
)
@click.option("--no-route-embedding", is_flag=True, help="Ablation: drop the Route Encoder.")
@click.option("--no-prediction", is_flag=True, help="Ablation: plan only, without integrated prediction.")
@click.option("--iterations", type=int, default=None, help="Ablation: decoder iterations K.")
@click.option(
    "--init-from",
    type=click.Path(path_type=Path),
    default=None,
    help="Fine-tune: start from this run folder's weights, model config and intention points "
    "(`bundled` for the checkpoint that ships with the package).",
)
@click.option("--quiet", is_flag=True, help="No progress bar.")
def train(
    data: Path,
    out: Path,
    preset: str,
    max_steps: int,
    devices: int,
    batch_size: int,
    lr: float,
    weight_decay: float,
    lr_schedule: str,
    warmup_steps: int,
    schedule_steps: int | None,
    ego_dropout: float,
    state_perturbation: float,
    num_workers: int,
    val_every: int,
    val_batches: int,
    checkpoint_every: int,
    accelerator: str,
    precision: str,
    intentions: Path | None,
    seed: int,
    ego_intention: str | None,
    no_route_embedding: bool,
    no_prediction: bool,
    iterations: int | None,
    init_from: Path | None,
    quiet: bool,
) -> None:
    """Train Int2Planner (resumes the run in --out); writes checkpoints and model.safetensors."""
    from int2planner.planners.int2planner import DEFAULT_CHECKPOINT
    from int2planner.training import TrainConfig
    from int2planner.training import train as run_training
    from int2planner.training.train import resolve_precision

    if init_from is not None and str(init_from) == "bundled":
        init_from = DEFAULT_CHECKPOINT
    precision, why = resolve_precision(precision, accelerator)
    click.echo(f"precision: {precision} ({why})")

    config = TrainConfig(
        data=data,
        out=out,
        preset=preset,
        max_steps=max_steps,
        devices=devices,
        batch_size=batch_size,
        lr=lr,
        weight_decay=weight_decay,
        lr_schedule=lr_schedule,
        warmup_steps=warmup_steps,
        schedule_steps=schedule_steps,
        ego_dropout=ego_dropout,
        state_perturbation=state_perturbation,
        num_workers=num_workers,
        val_every_n_steps=val_every,
        val_batches=val_batches,
        checkpoint_every_n_steps=checkpoint_every,
        accelerator=accelerator,
        precision=precision,
        intentions=intentions,
        seed=seed,
        ego_intention=ego_intention,
        route_embedding=False if no_route_embedding else None,
        integrated_prediction=False if no_prediction else None,
        iterations=iterations,
        init_from=init_from,
        progress=not quiet,
    )
    result = run_training(config)
    metrics = ", ".join(f"{k}={v:.4g}" for k, v in sorted(result.metrics.items()))
    click.echo(f"step {result.global_step}: wrote {result.weights}" + (f" ({metrics})" if metrics else ""))


@cli.command("fit-intentions")
@click.option("--data", type=click.Path(path_type=Path), required=True, help="Dataset folder.")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Intention points file (.npz).")
@click.option("--preset", default="paper", show_default=True, help="Preset whose mode counts to fit.")
@click.option("--max-scenarios", type=int, default=20000, show_default=True)
def fit_intentions_cmd(data: Path, out: Path, preset: str, max_scenarios: int) -> None:
    """K-means intention points per agent type (and the ego) over training-split endpoints."""
    from int2planner.training import fit_intentions

    seen = fit_intentions(data, out, preset=preset, max_scenarios=max_scenarios)
    click.echo(f"wrote {out} from endpoints: " + ", ".join(f"{k}={v}" for k, v in seen.items()))


_runtime_option = click.option(
    "--runtime",
    type=click.Choice(["torch", "onnx"]),
    default="torch",
    show_default=True,
    help="int2planner: run the network in torch or in onnxruntime (CPU; exported and cached on first "
    "use as RUN/model.onnx, see `int2planner export`).",
)
_planner_option = click.option(
    "--planner-option",
    "planner_options",
    multiple=True,
    metavar="KEY=VALUE",
    help="Set a field of the planner's config (int2planner_hybrid: HybridConfig, pdm_closed: "
    "PDMConfig), e.g. selection=confidence; repeatable.",
)
_onnx_option = click.option(
    "--onnx",
    "onnx_file",
    type=click.Path(path_type=Path),
    default=None,
    help="With --runtime onnx: this export of --checkpoint (`int2planner export`) instead of the cache.",
)


@cli.command()
@click.option("--out", type=click.Path(path_type=Path), required=True, help="ONNX file to write (.onnx).")
@click.option(
    "--checkpoint",
    type=click.Path(path_type=Path),
    default=None,
    help="Run folder (model.safetensors, config.json, intentions.npz); default: the bundled model.",
)
def export(out: Path, checkpoint: Path | None) -> None:
    """Export the Int2Planner network to ONNX (dynamic batch; FeatureBatch tensors in, last
    iteration's plans, logits, predictions out), with its metadata and OUT.json beside it."""
    from int2planner.model.onnx import export_checkpoint
    from int2planner.planners.int2planner import DEFAULT_CHECKPOINT

    if checkpoint is None:
        checkpoint = DEFAULT_CHECKPOINT
    elif not checkpoint.exists():
        raise InputError(f"--checkpoint {checkpoint}: no such file or folder")
    info = export_checkpoint(checkpoint, out)
    meta = info.metadata
    click.echo(
        f"wrote {info.path} and {info.sidecar.name} (preset {meta['config']['name']}, opset {meta['opset']}; "
        f"inputs {', '.join(meta['inputs'])}; outputs {', '.join(meta['outputs'])}; "
        f"plans within {info.max_plan_error_m:.1g} m of torch)"
    )


@cli.command()
@click.option("--data", type=click.Path(path_type=Path), required=True, help="Dataset folder.")
@click.option(
    "--planner",
    "planner_name",
    required=True,
    help="Planner name (e.g. idm, pdm_closed) or package.module:Class.",
)
@click.option("--checkpoint", type=click.Path(path_type=Path), default=None, help="Learned planner weights.")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Results file (.json).")
@click.option("--split", default="all", show_default=True, help="Split to evaluate (all = every split).")
@click.option(
    "--iteration", type=int, default=None, help="int2planner: output of decoder iteration k (default K)."
)
@_runtime_option
@_onnx_option
@_planner_option
@click.option("--quiet", is_flag=True, help="No progress bar.")
def evaluate(
    data: Path,
    planner_name: str,
    checkpoint: Path | None,
    out: Path,
    split: str,
    iteration: int | None,
    runtime: str,
    onnx_file: Path | None,
    planner_options: tuple[str, ...],
    quiet: bool,
) -> None:
    """Open-loop metrics of a planner: plan ADE/FDE, miss rate, prediction minADE6/minFDE6, OLS."""
    from int2planner.metrics.evaluate import evaluate_planner
    from int2planner.planners.registry import make_planner, parse_options
    from int2planner.store import Dataset

    options = parse_options(planner_options)
    planner = make_planner(planner_name, checkpoint, runtime=runtime, onnx=onnx_file, options=options)
    if iteration is not None:
        if not hasattr(planner, "use_iteration"):
            raise InputError(f"--iteration: planner {planner_name} has no decoder iterations")
        planner.use_iteration(iteration)
    ds = Dataset(data)
    splits = ds.info().get("splits", {})
    if split != "all" and split not in splits:
        raise InputError(f"--split {split}: not in {data} (splits: {', '.join(splits) or 'none'}, or all)")
    total = len(ds) if split == "all" else int(splits[split])
    if total == 0:
        raise InputError(f"--data {data}: no scenarios in split {split}")
    scenarios = ds.iter(split=None if split == "all" else split)
    result = evaluate_planner(scenarios, planner, planner_name, total=total, progress=not quiet)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    fmt = {k: ("null" if result[k] is None else f"{result[k]:.4f}") for k in ("plan_ade", "plan_fde", "ols")}
    failed = result["failed"]
    click.echo(
        f"{planner_name}: {result['scenarios']} scenarios, plan ADE {fmt['plan_ade']} m, "
        f"FDE {fmt['plan_fde']} m, OLS {fmt['ols']}"
        + (
            f", {len(failed)} failed (scored 0; first: {failed[0]['id']}: {failed[0]['error']})"
            if failed
            else ""
        )
        + f" -> {out}"
    )
    if failed and len(failed) == result["scenarios"]:
        raise SystemExit(1)  # nothing was scored: the planner, not the data, is broken


@cli.command()
@click.option("--data", type=click.Path(path_type=Path), required=True, help="Dataset (15 s scenarios).")
@click.option(
    "--planner",
    "planner_name",
    required=True,
    help="Planner name (e.g. idm, pdm_closed) or package.module:Class.",
)
@click.option("--checkpoint", default=None, help="Learned planner weights.")
@_runtime_option
@_onnx_option
@_planner_option
@click.option("--mode", type=click.Choice(["nonreactive", "reactive"]), default="nonreactive")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Results file (.json).")
@click.option("--workers", type=int, default=1, show_default=True, help="Processes (one SUMO each).")
@click.option("--ray", "ray_address", default=None, help="Ray cluster address ('local' starts one here).")
@click.option(
    "--threads",
    type=int,
    default=1,
    show_default=True,
    help="Intra-op threads of each simulation process (the same in every backend: results are too).",
)
@click.option("--split", "split_file", type=click.Path(path_type=Path), default=None, help="A split file.")
@click.option("--limit", type=int, default=None, help="Only the first N scenarios.")
@click.option("--max-steps", type=int, default=150, show_default=True, help="Planner steps per scenario.")
@click.option("--step-budget-s", type=float, default=1.0, show_default=True, help="Time budget per step [s].")
@click.option(
    "--budget-clock",
    type=click.Choice(["compute", "wall"]),
    default="compute",
    show_default=True,
    help="How a step's time is measured: 'wall' is nuPlan's rule (wall time); 'compute' the smaller "
    "of wall and the thread's CPU time (a starved process on a shared machine does not fail).",
)
@click.option(
    "--save-episodes",
    "episodes_dir",
    type=click.Path(path_type=Path),
    default=None,
    help="Save each episode (for `animate` and reports) to DIR/<planner>_<mode>/<scenario>.npz.",
)
@click.option("--quiet", is_flag=True, help="No progress bar.")
def simulate(
    data: Path,
    planner_name: str,
    checkpoint: str | None,
    runtime: str,
    onnx_file: Path | None,
    planner_options: tuple[str, ...],
    mode: str,
    out: Path,
    workers: int,
    ray_address: str | None,
    threads: int,
    split_file: Path | None,
    limit: int | None,
    max_steps: int,
    step_budget_s: float,
    budget_clock: str,
    episodes_dir: Path | None,
    quiet: bool,
) -> None:
    """Closed-loop simulation in SUMO, scored with nuPlan's closed-loop metrics (resumable)."""
    from int2planner.planners.registry import make_planner, parse_options
    from int2planner.simulation.episode import EpisodeConfig
    from int2planner.simulation.runner import PlannerSpec, SimulateConfig, mode_of, run_simulation
    from int2planner.simulation.splits import read_split
    from int2planner.store import Dataset

    # bad names, user classes, checkpoints, options and exports fail here, exit 2 (and --runtime
    # onnx exports here, once, for every worker)
    options = parse_options(planner_options)
    make_planner(planner_name, checkpoint, runtime=runtime, onnx=onnx_file, options=options)
    if max_steps < 1 or step_budget_s <= 0:
        raise InputError(f"--max-steps {max_steps} / --step-budget-s {step_budget_s}: must be positive")
    ids = read_split(split_file) if split_file is not None else None
    if limit is not None:
        ids = tuple((ids if ids is not None else Dataset(data).ids())[: max(limit, 0)])
    config = SimulateConfig(
        data=data,
        planner=PlannerSpec(
            planner_name,
            checkpoint,
            runtime,
            None if onnx_file is None else str(onnx_file.resolve()),
            tuple(options.items()),
        ),
        episode=EpisodeConfig(
            mode=mode_of(mode), max_steps=max_steps, step_budget_s=step_budget_s, budget_clock=budget_clock
        ),
        workers=workers,
        ray_address=ray_address,
        threads=threads,
        scenario_ids=ids,
        episodes_dir=episodes_dir,
    )
    result = run_simulation(config, out, progress=not quiet)
    click.echo(
        f"{planner_name} ({mode}): score {result['score']:.4f} over {result['scenarios']} scenarios, "
        f"{len(result['failed'])} failed, {result['steps_per_s']} steps/s -> {out}"
    )
    if episodes_dir is not None:
        saved = len(result.get("episodes", {}))
        click.echo(f"saved {saved} episode(s) to {result['settings']['episodes_dir']}")
    if result["scenarios"] and len(result["failed"]) == result["scenarios"]:
        first = result["failed"][0]
        click.echo(f"error: every scenario failed (first: {first}); see {out}", err=True)
        raise SystemExit(1)


@cli.command()
@click.argument("episode", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Animation file (.gif or .mp4).")
@click.option(
    "--data",
    type=click.Path(path_type=Path),
    default=None,
    help="Draw the full map from this dataset (default: the map saved with the episode).",
)
@click.option("--fps", type=int, default=10, show_default=True, help="Frames per second (10: real time).")
@click.option("--stride", type=int, default=1, show_default=True, help="Draw every STRIDE-th frame.")
def animate(episode: Path, out: Path, data: Path | None, fps: int, stride: int) -> None:
    """Animate an episode saved by `simulate --save-episodes` (a GIF, or an MP4 with ffmpeg)."""
    from int2planner.viz.animate import animate_episode

    written = animate_episode(episode, out, dataset=data, fps=fps, stride=stride)
    click.echo(f"wrote {written}")


@cli.command()
@click.option("--data", type=click.Path(path_type=Path), required=True, help="Dataset folder.")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Split file (.json).")
@click.option("--kind", type=click.Choice(["val", "hard"]), required=True)
@click.option("--result", "result_path", type=click.Path(path_type=Path), default=None, help="simulate JSON.")
@click.option("--per-type", type=int, default=None, help="Scenarios per type (val 100, hard 20).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--from-split", default="val", show_default=True, help="Dataset split for val (or all).")
@click.option(
    "--by",
    type=click.Choice(["scenario_type", "network"]),
    default="scenario_type",
    show_default=True,
    help="Per scenario type (nuPlan's Val14) or per network type (grid, random, spider, osm).",
)
def split(
    data: Path,
    out: Path,
    kind: str,
    result_path: Path | None,
    per_type: int | None,
    seed: int,
    from_split: str,
    by: str,
) -> None:
    """Benchmark splits: val (up to 100 per type) or hard (where PDM-Closed scores worst)."""
    from int2planner.simulation.splits import write_split

    s = write_split(
        kind, data, out, result_path, per_type, seed, None if from_split == "all" else from_split, by
    )
    groups = "types" if by == "scenario_type" else "network types"
    click.echo(f"wrote {len(s['scenarios'])} scenarios ({len(s['by_type'])} {groups}) to {out}")


@cli.command()
@click.argument("results", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Report folder (index.html).")
@click.option(
    "--animations",
    type=int,
    default=None,
    help="At most N animated episodes per run, failed first, then the lowest scores "
    "(default: every failed one and the 3 lowest-scoring).",
)
@click.option(
    "--no-animations", is_flag=True, help="Draw no animations (pictures already in OUT are linked)."
)
@click.option(
    "--data",
    "dataset",
    type=click.Path(path_type=Path),
    default=None,
    help="Dataset whose map the animations draw (default: the map saved with each episode).",
)
@click.option("--title", default="int2planner report", show_default=True, help="Page title.")
def report(
    results: tuple[Path, ...],
    out: Path,
    animations: int | None,
    no_animations: bool,
    dataset: Path | None,
    title: str,
) -> None:
    """A static HTML report (OUT/index.html, opens offline) of simulate / evaluate result files."""
    from int2planner.viz.report import build_report

    if animations is not None and animations < 0:
        raise InputError(f"--animations {animations}: must be 0 or more")
    index, warnings = build_report(
        list(results), out, animations=0 if no_animations else animations, dataset=dataset, title=title
    )
    for w in warnings:
        click.echo(f"warning: {w}", err=True)
    click.echo(f"wrote {index} ({len(results)} result file{'s' if len(results) != 1 else ''})")


def main(argv: list[str] | None = None) -> int:
    """Entry point: runs the CLI and maps errors to exit codes."""
    try:
        cli.main(args=argv, prog_name="int2planner", standalone_mode=False)
    except InputError as e:
        click.echo(f"error: {e}", err=True)
        return 2
    except click.exceptions.Exit as e:
        return int(e.exit_code)
    except click.ClickException as e:
        e.show()
        return 2
    except click.Abort:
        click.echo("aborted", err=True)
        return 1
    except KeyboardInterrupt:
        click.echo("interrupted: what was written is kept; rerun the same command to resume", err=True)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
