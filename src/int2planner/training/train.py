"""Training runs: one folder per run, resumable, with the exported model at the end.

Run folder layout::

    RUN/config.json              the model config (the preset, resolved)
    RUN/intentions.npz           cluster intention points (fitted on the training split or given)
    RUN/checkpoints/last.ckpt    Lightning checkpoint (weights, optimizer, loop state); resumed from
    RUN/logs/version_N/metrics.csv   CSV logs (one version per start)
    RUN/model.safetensors        final weights (with config.json and intentions.npz: the model)
"""

from __future__ import annotations

import itertools
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from int2planner.errors import InputError
from int2planner.features.augment import StatePerturbation
from int2planner.features.config import EgoIntention
from int2planner.features.intentions import IntentionPoints, fit_intention_points
from int2planner.model.config import Int2PlannerConfig, get_preset
from int2planner.model.io import CONFIG, INTENTIONS, WEIGHTS, LoadedModel, load_model, save_model
from int2planner.store import Dataset
from int2planner.training.data import ScenarioStream, StreamPosition, make_loader, split_counts
from int2planner.training.schedule import LR_SCHEDULES

LAST_CKPT = "checkpoints/last.ckpt"
PRECISIONS = ("auto", "32-true", "bf16-mixed")
CPU_BF16_FLAGS = ("amx_bf16", "avx512_bf16")  # /proc/cpuinfo flags of native bf16 matmuls


def auto_precision(device: str, cuda_bf16: bool = False, cpu_flags: frozenset[str] = frozenset()) -> str:
    """``--precision auto``: ``bf16-mixed`` where the hardware runs bf16 natively (a CUDA GPU
    with bf16, a CPU with AMX or AVX512_BF16), else ``32-true`` (bf16 emulated on other CPUs is
    slower than float32). ``device``: ``cuda`` or ``cpu`` (anything else: ``32-true``)."""
    if device == "cuda":
        return "bf16-mixed" if cuda_bf16 else "32-true"
    if device == "cpu" and any(f in cpu_flags for f in CPU_BF16_FLAGS):
        return "bf16-mixed"
    return "32-true"


def cpu_flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> frozenset[str]:
    """The CPU's feature flags (the first ``flags`` line of /proc/cpuinfo; none elsewhere)."""
    try:
        with open(cpuinfo) as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "flags":
                    return frozenset(value.split())
    except OSError:
        pass
    return frozenset()


def resolve_precision(precision: str, accelerator: str) -> tuple[str, str]:
    """The Lightning precision for ``--precision`` on ``--accelerator`` (explicit values are kept)
    and why, e.g. ``("bf16-mixed", "auto: the CPU has amx_bf16")``."""
    if precision != "auto":
        return precision, "as given"
    cuda = accelerator in ("gpu", "cuda") or (accelerator == "auto" and torch.cuda.is_available())
    if cuda:
        bf16 = torch.cuda.is_available() and torch.cuda.is_bf16_supported()
        chosen = auto_precision("cuda", cuda_bf16=bf16)
        return chosen, f"auto: the GPU {'runs' if bf16 else 'has no'} bf16"
    if accelerator not in ("cpu", "auto"):
        return "32-true", f"auto: accelerator {accelerator}"
    flags = cpu_flags()
    chosen = auto_precision("cpu", cpu_flags=flags)
    found = [f for f in CPU_BF16_FLAGS if f in flags]
    return chosen, "auto: the CPU has " + (
        " and ".join(found) if found else "neither amx_bf16 nor avx512_bf16"
    )


@dataclass(frozen=True)
class TrainConfig:
    """Settings of a training run (the CLI builds it; ``__post_init__`` checks the numbers)."""

    data: Path
    out: Path
    preset: str = "cpu"
    max_steps: int = 1000
    devices: int = 1
    batch_size: int = 32
    lr: float = 1e-4
    weight_decay: float = 0.01
    lr_schedule: str = "constant"  # or "cosine": warm-up, then cosine decay to 1% at max_steps
    warmup_steps: int = 0
    ego_dropout: float = 0.0  # PlanTF's state dropout: hide the ego's history and speed with this p
    state_perturbation: float = 0.0  # PlanTF's state perturbation: move the ego off its log with this p
    schedule_steps: int | None = None  # cosine length; None: max_steps (set it to extend a run in stages)
    num_workers: int = 1
    val_every_n_steps: int = 500
    val_batches: int = 20
    checkpoint_every_n_steps: int = 200
    seed: int = 0
    accelerator: str = "auto"  # Lightning's: a GPU when there is one, else the CPU
    # "auto": bf16-mixed where the hardware has native bf16 (resolve_precision), else 32-true;
    # "bf16-mixed": bf16 linear layers (AMX CPUs, GPUs), ~1.4x on an AMX CPU
    precision: str = "auto"
    intentions: Path | None = None
    intention_scenarios: int = 2000
    train_split: str = "train"
    val_split: str = "val"
    progress: bool = True
    # the paper's ablation switches on top of the preset (None keeps the preset's value)
    ego_intention: str | None = None  # route_all / route_primary / cluster
    route_embedding: bool | None = None
    integrated_prediction: bool | None = None
    iterations: int | None = None
    # fine-tuning: start from this run folder's weights, model config and intention points
    init_from: Path | None = None

    def __post_init__(self) -> None:
        for name in ("max_steps", "devices", "batch_size", "val_every_n_steps", "checkpoint_every_n_steps"):
            if getattr(self, name) < 1:
                raise InputError(f"--{name.replace('_', '-')}: {getattr(self, name)}, expected >= 1")
        if self.num_workers < 0 or self.val_batches < 0:
            raise InputError("--num-workers and --val-batches must be >= 0")
        if self.precision not in PRECISIONS:
            raise InputError(f"--precision {self.precision}: expected one of {', '.join(PRECISIONS)}")
        if self.lr <= 0 or self.weight_decay < 0:
            raise InputError(f"--lr {self.lr} must be > 0 and --weight-decay {self.weight_decay} >= 0")
        if self.lr_schedule not in LR_SCHEDULES:
            raise InputError(f"--lr-schedule {self.lr_schedule}: expected one of {', '.join(LR_SCHEDULES)}")
        if self.lr_schedule == "constant" and (self.warmup_steps or self.schedule_steps is not None):
            raise InputError("--warmup-steps and --schedule-steps apply to --lr-schedule cosine only")
        if self.schedule_steps is not None and self.schedule_steps < 1:
            raise InputError(f"--schedule-steps {self.schedule_steps}: expected >= 1")
        total = self.schedule_steps or self.max_steps
        if not 0 <= self.warmup_steps < total:
            raise InputError(f"--warmup-steps {self.warmup_steps}: expected 0 <= steps < {total} (schedule)")
        valid_intentions = [str(e) for e in EgoIntention]
        if self.ego_intention is not None and self.ego_intention not in valid_intentions:
            raise InputError(
                f"--ego-intention {self.ego_intention}: expected one of {', '.join(valid_intentions)}"
            )
        if not 0.0 <= self.state_perturbation <= 1.0:
            raise InputError(f"--state-perturbation {self.state_perturbation}: expected a probability")
        if not 0.0 <= self.ego_dropout < 1.0:
            raise InputError(f"--ego-dropout {self.ego_dropout}: expected a probability in [0, 1)")
        if self.iterations is not None and self.iterations < 1:
            raise InputError(f"--iterations {self.iterations}: expected >= 1")
        ablation = (self.ego_intention, self.route_embedding, self.integrated_prediction, self.iterations)
        if self.init_from is not None and any(v is not None for v in ablation):
            raise InputError("--init-from takes the model config of its run: no ablation switches with it")


@dataclass(frozen=True)
class TrainResult:
    run_dir: Path
    global_step: int
    weights: Path
    metrics: dict[str, float]


def _init_model(cfg: TrainConfig) -> LoadedModel | None:
    """The run ``--init-from`` names, loaded (weights, config, intention points), or None."""
    if cfg.init_from is None:
        return None
    return load_model(cfg.init_from)


def _resolve_config(cfg: TrainConfig, init: LoadedModel | None = None) -> Int2PlannerConfig:
    if init is not None:
        model_cfg = init.config
    else:
        try:
            model_cfg = get_preset(cfg.preset)
        except KeyError as e:
            raise InputError(f"--preset {cfg.preset}: {e.args[0]}") from None
        model_cfg = model_cfg.with_ablation(
            ego_intention=None if cfg.ego_intention is None else EgoIntention(cfg.ego_intention),
            route_embedding=cfg.route_embedding,
            integrated_prediction=cfg.integrated_prediction,
            iterations=cfg.iterations,
        )
    existing = cfg.out / CONFIG
    if existing.is_file():
        try:
            old = Int2PlannerConfig.from_dict(json.loads(existing.read_text()))
        except (json.JSONDecodeError, ValueError) as e:
            raise InputError(f"{existing}: unreadable run config ({e})") from None
        if old != model_cfg:
            raise InputError(
                f"--out {cfg.out}: holds a run of preset {old.name!r} with another config; "
                "use a new --out or the same --preset and switches to resume"
            )
    return model_cfg


def _intentions(
    cfg: TrainConfig, model_cfg: Int2PlannerConfig, ds: Dataset, init: LoadedModel | None = None
) -> IntentionPoints:
    path = cfg.out / INTENTIONS
    if path.is_file():
        pts = IntentionPoints.load(path)
    elif init is not None:
        init_dir = Path(cfg.init_from or "")
        init_dir = init_dir.parent if init_dir.suffix == ".safetensors" else init_dir
        shutil.copyfile(init_dir / INTENTIONS, path)
        pts = IntentionPoints.load(path)
    elif cfg.intentions is not None:
        if not cfg.intentions.is_file():
            raise InputError(f"--intentions {cfg.intentions}: no such file")
        pts = IntentionPoints.load(cfg.intentions)
        shutil.copyfile(cfg.intentions, path)
    else:
        scenarios = itertools.islice(ds.iter(split=cfg.train_split), cfg.intention_scenarios)
        fc = model_cfg.features
        fitted, _ = fit_intention_points(
            scenarios, fc.num_agent_modes, fc.num_ego_intentions, fc.future_steps
        )
        fitted.save(path)
        pts = IntentionPoints.load(path)  # the stored (float32) values, as a resumed run sees them
    fc = model_cfg.features
    if pts.num_agent_modes != fc.num_agent_modes or pts.num_ego_modes != fc.num_ego_intentions:
        raise InputError(
            f"{path}: {pts.num_agent_modes} agent / {pts.num_ego_modes} ego modes, preset {model_cfg.name!r} "
            f"needs {fc.num_agent_modes} / {fc.num_ego_intentions}"
        )
    return pts


def _checkpoint_step(path: Path, optimizer: dict[str, Any]) -> int:
    """The step of a Lightning checkpoint to resume; a torn or foreign file, or one trained with
    other optimizer settings (``optimizer``: the module's lr hyper-parameters), is an InputError."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises RuntimeError / pickle errors / EOFError on torn files
        raise InputError(
            f"{path}: unreadable checkpoint ({type(e).__name__}); delete it to resume from the "
            "step*.ckpt beside it, or use a new --out"
        ) from None
    saved = {
        "lr_schedule": "constant",
        "ego_dropout": 0.0,
        "state_perturbation": 0.0,
        **ckpt.get("hyper_parameters", {}),
    }
    keys = ["lr", "weight_decay", "lr_schedule", "ego_dropout", "state_perturbation"]
    if optimizer["lr_schedule"] != "constant":
        keys += ["total_steps", "warmup_steps"]
    flag = {"total_steps": "--max-steps/--schedule-steps"}
    for k in keys:
        if k in saved and saved[k] != optimizer[k]:
            raise InputError(
                f"{flag.get(k, '--' + k.replace('_', '-'))}: the run in {path.parent.parent} was "
                f"trained with {k} = {saved[k]}, not {optimizer[k]}; resume with the same settings "
                "or use a new --out"
            )
    return int(ckpt.get("global_step", 0))


def train(cfg: TrainConfig) -> TrainResult:
    """Train (or resume) the run in ``cfg.out``; export the model when done."""
    import lightning.pytorch as pl
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.loggers import CSVLogger

    from int2planner.training.module import Int2PlannerModule

    init = _init_model(cfg)
    model_cfg = _resolve_config(cfg, init)
    if not cfg.data.exists():
        raise InputError(f"--data {cfg.data}: no such folder")
    ds = Dataset(cfg.data)
    if sum(split_counts(ds, cfg.train_split)) == 0:
        raise InputError(f"--data {cfg.data}: no scenarios in the {cfg.train_split!r} split")
    try:
        cfg.out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--out {cfg.out}: cannot create ({e.strerror or e})") from None
    (cfg.out / CONFIG).write_text(model_cfg.to_json())
    intentions = _intentions(cfg, model_cfg, ds, init)

    pl.seed_everything(cfg.seed, workers=True, verbose=False)
    last = cfg.out / LAST_CKPT
    optimizer = {
        "lr": float(cfg.lr),
        "weight_decay": float(cfg.weight_decay),
        "lr_schedule": cfg.lr_schedule,
        "total_steps": int(cfg.schedule_steps or cfg.max_steps),
        "warmup_steps": int(cfg.warmup_steps),
        "ego_dropout": float(cfg.ego_dropout),
        "state_perturbation": float(cfg.state_perturbation),
    }
    resume_step = _checkpoint_step(last, optimizer) if last.is_file() else 0
    train_stream = ScenarioStream(
        cfg.data,
        cfg.train_split,
        model_cfg.features,
        intentions,
        infinite=True,
        seed=cfg.seed,
        batch_size=cfg.batch_size,
        position=StreamPosition(consumed_batches=resume_step),
        perturbation=StatePerturbation(p=cfg.state_perturbation) if cfg.state_perturbation else None,
    )
    train_loader = make_loader(train_stream, cfg.batch_size, cfg.num_workers)
    has_val = cfg.val_batches > 0 and sum(split_counts(ds, cfg.val_split)) > 0
    val_loader = None
    if has_val:
        val_stream = ScenarioStream(cfg.data, cfg.val_split, model_cfg.features, intentions, infinite=False)
        val_loader = make_loader(val_stream, cfg.batch_size, min(cfg.num_workers, 1))

    module = Int2PlannerModule(model_cfg.to_dict(), **optimizer)
    if init is not None and resume_step == 0:  # a resumed run has its own weights
        module.model.load_state_dict(init.model.state_dict(), strict=True)
    checkpoint = ModelCheckpoint(
        dirpath=cfg.out / "checkpoints",
        filename="step{step}",
        every_n_train_steps=cfg.checkpoint_every_n_steps,
        save_top_k=1,
        save_last=True,
        auto_insert_metric_name=False,
    )
    precision, _ = resolve_precision(cfg.precision, cfg.accelerator)
    trainer = pl.Trainer(
        accelerator=cfg.accelerator,
        devices=cfg.devices,
        precision=precision,  # type: ignore[arg-type]
        max_steps=cfg.max_steps,
        max_epochs=-1,
        logger=CSVLogger(cfg.out, name="logs"),
        callbacks=[checkpoint],
        val_check_interval=cfg.val_every_n_steps if has_val else None,
        check_val_every_n_epoch=None,
        limit_val_batches=cfg.val_batches if has_val else 0,
        num_sanity_val_steps=0,
        log_every_n_steps=min(50, cfg.max_steps),
        enable_progress_bar=cfg.progress,
        enable_model_summary=False,
    )
    trainer.fit(
        module,
        train_dataloaders=train_loader,
        val_dataloaders=val_loader,
        ckpt_path=last if last.is_file() else None,
        weights_only=True,
    )
    trainer.save_checkpoint(last, weights_only=False)
    metrics: dict[str, Any] = {k: float(v) for k, v in trainer.callback_metrics.items()}
    weights = cfg.out / WEIGHTS
    if trainer.is_global_zero:
        weights = save_model(cfg.out, module.model, model_cfg, intentions)
    return TrainResult(
        run_dir=cfg.out, global_step=int(trainer.global_step), weights=weights, metrics=metrics
    )


def fit_intentions(
    data: Path, out: Path, preset: str = "paper", max_scenarios: int = 20_000, split: str = "train"
) -> dict[str, int]:
    """Fit the cluster intention points of ``preset`` on ``split`` of ``data``; write ``out``."""
    try:
        fc = get_preset(preset).features
    except KeyError as e:
        raise InputError(f"--preset {preset}: {e.args[0]}") from None
    ds = Dataset(data)
    if sum(split_counts(ds, split)) == 0:
        raise InputError(f"--data {data}: no scenarios in the {split!r} split")
    scenarios = itertools.islice(ds.iter(split=split), max_scenarios)
    pts, seen = fit_intention_points(scenarios, fc.num_agent_modes, fc.num_ego_intentions, fc.future_steps)
    out.parent.mkdir(parents=True, exist_ok=True)
    pts.save(out)
    return seen
