"""The Int2Planner network as ONNX: export (``int2planner export``) and an onnxruntime session
that stands in for the torch module (``--runtime onnx`` of ``evaluate`` and ``simulate``).

The exported graph is the evaluation forward pass (last decoder iteration only). Inputs are the
:class:`~int2planner.features.batch.FeatureBatch` tensors the network reads, under their field
names (:data:`INPUTS`); outputs are :data:`OUTPUTS`, those the model has (``predictions`` and
``prediction_logits`` with integrated prediction, ``plan_velocities`` with a trajectory basis).
The batch axis and the agent, map and route axes are dynamic (``batch``, ``agents``,
``map_polylines``, ``route_polylines``); the agent axis has at least two rows in the graph (the
exporter fixes the ``agents > 1`` branch of the network), so a sample with the ego alone is padded
with one invalid row, which no valid token attends, and its prediction is dropped.

What the runtime checks travels inside the ``.onnx`` file, as ONNX metadata (``int2planner.*``
keys: the format, the model config, the input and output names, the SHA-256 of the weights it was
exported from, a hash of the network's code); ``<file>.json`` beside it holds the same for people.
Files are written atomically (a temporary file in the same folder, then a rename).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import tempfile
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from int2planner.errors import InputError
from int2planner.features.batch import FeatureBatch
from int2planner.features.columns import AgentFeature, MapFeature, RouteFeature
from int2planner.model.config import Int2PlannerConfig
from int2planner.model.io import WEIGHTS, LoadedModel, load_model
from int2planner.model.network import Int2PlannerModel, Int2PlannerOutput

FORMAT = "int2planner-onnx/1"
ONNX_FILE = "model.onnx"  # the cache name inside a run folder
SIDECAR_SUFFIX = ".json"  # model.onnx -> model.onnx.json
PLAN_TOLERANCE_M = 1e-3  # an export whose plans differ from torch's by more is refused
RUNTIMES = ("torch", "onnx")

INPUTS = (
    "agents",
    "agents_mask",
    "agents_valid",
    "agent_pose",
    "map_polylines",
    "map_mask",
    "route_polylines",
    "route_mask",
    "ego_intention",
    "ego_intention_valid",
    "agent_intention",
)
OUTPUTS = ("plans", "plan_logits", "predictions", "prediction_logits", "plan_velocities")
_AGENT_INPUTS = ("agents", "agents_mask", "agents_valid", "agent_pose", "agent_intention")
_MAP_INPUTS = ("map_polylines", "map_mask")
_ROUTE_INPUTS = ("route_polylines", "route_mask")
# the network's code: an export made by other code is stale (a cached one is made again)
_CODE_FILES = ("network.py", "layers.py", "basis.py", "onnx.py")


def require_onnx() -> None:
    """:class:`InputError` naming the missing package when onnx, onnxruntime or onnxscript (the
    exporter's) is not installed (they are dependencies of the package; a trimmed environment)."""
    import importlib.util

    missing = [m for m in ("onnx", "onnxruntime", "onnxscript") if importlib.util.find_spec(m) is None]
    if missing:
        raise InputError(
            f"ONNX export / --runtime onnx: {', '.join(missing)} not installed "
            f"(pip install {' '.join(missing)})"
        )


def output_names(config: Int2PlannerConfig) -> tuple[str, ...]:
    """The outputs an export of a model with ``config`` has, in order."""
    mc = config.model
    names = ["plans", "plan_logits"]
    if mc.integrated_prediction:
        names += ["predictions", "prediction_logits"]
    if mc.trajectory_basis:
        names.append("plan_velocities")
    return tuple(names)


class _TracedBatch(FeatureBatch):
    """A batch whose ``batch_size`` stays symbolic while exporting (``int()`` would fix it)."""

    @property
    def batch_size(self) -> int:
        return self.agents.shape[0]  # type: ignore[return-value]


class _LastIteration(nn.Module):
    """The network's evaluation pass with the batch's tensors as separate arguments and the last
    iteration's outputs as a tuple (what ``torch.onnx.export`` traces)."""

    def __init__(self, model: Int2PlannerModel):
        super().__init__()
        self.model = model
        self.outputs = output_names(model.config)

    def forward(
        self,
        agents: torch.Tensor,
        agents_mask: torch.Tensor,
        agents_valid: torch.Tensor,
        agent_pose: torch.Tensor,
        map_polylines: torch.Tensor,
        map_mask: torch.Tensor,
        route_polylines: torch.Tensor,
        route_mask: torch.Tensor,
        ego_intention: torch.Tensor,
        ego_intention_valid: torch.Tensor,
        agent_intention: torch.Tensor,
    ) -> tuple[torch.Tensor, ...]:
        batch = _TracedBatch(
            agents=agents,
            agents_mask=agents_mask,
            agents_valid=agents_valid,
            agent_types=None,  # type: ignore[arg-type]  (the network does not read these)
            agent_pose=agent_pose,
            agent_index=None,  # type: ignore[arg-type]
            map_polylines=map_polylines,
            map_mask=map_mask,
            route_polylines=route_polylines,
            route_mask=route_mask,
            ego_intention=ego_intention,
            ego_intention_valid=ego_intention_valid,
            agent_intention=agent_intention,
            origin=None,  # type: ignore[arg-type]
        )
        out = self.model(batch, all_iterations=False)
        found = {
            "plans": out.plans,
            "plan_logits": out.plan_logits,
            "predictions": out.predictions,
            "prediction_logits": out.prediction_logits,
            "plan_velocities": out.plan_velocities,
        }
        return tuple(found[name][-1] for name in self.outputs)  # type: ignore[index]


def example_batch(config: Int2PlannerConfig, batch_size: int = 2, seed: int = 0) -> FeatureBatch:
    """Random model inputs of ``config`` with partly padded masks (the export's example: sizes
    above 1 on every dynamic axis, or the exporter fixes them; other sizes on each axis)."""
    fc = config.features
    g = torch.Generator().manual_seed(seed)
    B, Th, Np = batch_size, fc.history_steps, fc.polyline_points
    A, Pm, Pr = min(fc.max_agents, 3), min(fc.max_map_polylines, 5), min(fc.max_route_polylines, 4)

    def points_mask(*shape: int) -> torch.Tensor:
        mask = torch.rand(*shape, generator=g) < 0.7
        mask[..., -1] = True  # every element valid somewhere (the present step / a point)
        return mask

    agents_mask = points_mask(B, A, Th)
    agents_mask[:, 0] = True  # the ego's full history
    ego_valid = torch.rand(B, fc.num_ego_intentions, generator=g) < 0.8
    ego_valid[:, 0] = True
    return FeatureBatch(
        agents=torch.randn(B, A, Th, len(AgentFeature), generator=g) * 5,
        agents_mask=agents_mask,
        agents_valid=torch.ones(B, A, dtype=torch.bool),
        agent_types=torch.zeros(B, A, dtype=torch.long),
        agent_pose=torch.randn(B, A, 3, generator=g) * 5,
        agent_index=torch.arange(A).expand(B, A).contiguous(),
        map_polylines=torch.randn(B, Pm, Np, len(MapFeature), generator=g) * 10,
        map_mask=points_mask(B, Pm, Np),
        route_polylines=torch.randn(B, Pr, Np, len(RouteFeature), generator=g) * 10,
        route_mask=points_mask(B, Pr, Np),
        ego_intention=torch.randn(B, fc.num_ego_intentions, 2, generator=g) * 30,
        ego_intention_valid=ego_valid,
        agent_intention=torch.randn(B, A, fc.num_agent_modes, 2, generator=g) * 30,
        origin=torch.zeros(B, 3, dtype=torch.float64),
    )


def _dynamic_shapes(config: Int2PlannerConfig) -> dict[str, dict[int, Any]]:
    from torch.export import Dim

    fc = config.features

    def dim(name: str, low: int, high: int) -> Any:
        return Dim(name, min=low, max=high) if high >= 2 else None

    batch = Dim("batch", min=1, max=1024)
    agents = dim("agents", 2, fc.max_agents)
    map_p = dim("map_polylines", 1, fc.max_map_polylines)
    route_p = dim("route_polylines", 1, fc.max_route_polylines)
    shapes: dict[str, dict[int, Any]] = {}
    for name in INPUTS:
        axes = {0: batch}
        second = {**dict.fromkeys(_AGENT_INPUTS, agents), **dict.fromkeys(_MAP_INPUTS, map_p)}
        second.update(dict.fromkeys(_ROUTE_INPUTS, route_p))
        if second.get(name) is not None:
            axes[1] = second[name]
        shapes[name] = axes
    return shapes


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def code_hash() -> str:
    """A hash of the network's source files (a cached export of other code is made again)."""
    h = hashlib.sha256()
    here = Path(__file__).parent
    for name in _CODE_FILES:
        h.update((here / name).read_bytes())
    return h.hexdigest()[:16]


def weights_path(checkpoint: Path | str) -> Path:
    """``model.safetensors`` of a run folder, or the ``.safetensors`` file given."""
    p = Path(checkpoint)
    return p if p.suffix == ".safetensors" else p / WEIGHTS


def _network_config(config: Int2PlannerConfig) -> dict[str, Any]:
    """The parts of a config that make the network and its inputs (the loss weights do not)."""
    d = config.to_dict()
    return {"features": d["features"], "model": d["model"]}


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """The exporter's progress lines, warnings and log records off (one line is the CLI's)."""
    loggers = [logging.getLogger(n) for n in ("torch.onnx", "torch.export", "torch._dynamo", "onnxscript")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _check_writable(out: Path) -> None:
    """An :class:`InputError` now, not after the export, when ``out`` cannot be written."""
    flag = f"--out {out}"
    if out.suffix != ".onnx":
        raise InputError(f"{flag}: expected a file name ending in .onnx")
    if out.is_dir():
        raise InputError(f"{flag}: is a folder")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        probe = out.with_name(f".{out.name}.{os.getpid()}.probe")
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise InputError(f"{flag}: cannot write ({e.strerror or e})") from None


@dataclass(frozen=True)
class ExportInfo:
    """What :func:`export_onnx` wrote and how close its plans came to torch's on the example."""

    path: Path
    sidecar: Path
    metadata: dict[str, Any]
    max_plan_error_m: float


def export_onnx(
    loaded: LoadedModel, out: Path | str, weights_sha256: str = "", opset: int | None = None
) -> ExportInfo:
    """Export ``loaded.model`` to ``out`` (``.onnx``) with its metadata and ``out.json``.

    The export is checked before it is kept: onnxruntime runs it on :func:`example_batch` (and
    on a batch of one) and its plans must match torch's within :data:`PLAN_TOLERANCE_M`, or a
    ``RuntimeError`` is raised. Raises :class:`InputError` when ``out`` cannot be written.
    """
    require_onnx()
    out = Path(out)
    _check_writable(out)
    config = loaded.config
    model = loaded.model.float().cpu().eval()
    wrapper = _LastIteration(model).eval()
    names = output_names(config)
    example = example_batch(config, batch_size=2)
    args = tuple(getattr(example, n) for n in INPUTS)
    with _quiet_exporter(), torch.inference_mode(False), torch.no_grad():
        program = torch.onnx.export(
            wrapper,
            args,
            None,
            input_names=list(INPUTS),
            output_names=list(names),
            dynamic_shapes=_dynamic_shapes(config),
            opset_version=opset,
            dynamo=True,
            verbose=False,
        )
    proto = program.model_proto
    metadata: dict[str, Any] = {
        "format": FORMAT,
        "config": config.to_dict(),
        "inputs": list(INPUTS),
        "outputs": list(names),
        "weights_sha256": weights_sha256,
        "code": code_hash(),
        "dynamic_axes": {"batch": 1, "agents": 2, "map_polylines": 1, "route_polylines": 1},  # minima
        "torch": torch.__version__,
        "opset": int(next((o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")), 0)),
    }
    for key, value in metadata.items():
        entry = proto.metadata_props.add()
        entry.key = f"int2planner.{key}"
        entry.value = value if isinstance(value, str) else json.dumps(value)
    data = proto.SerializeToString()
    error = _max_plan_error(model, data, config)
    if not error <= PLAN_TOLERANCE_M:
        raise RuntimeError(
            f"ONNX export of {config.name!r}: plans differ from torch's by {error:.2g} m "
            f"(> {PLAN_TOLERANCE_M} m); not written"
        )
    try:
        _atomic_write(out, data)
        sidecar = out.with_name(out.name + SIDECAR_SUFFIX)
        _atomic_write(sidecar, (json.dumps(metadata, indent=1) + "\n").encode())
    except OSError as e:
        raise InputError(f"--out {out}: cannot write ({e.strerror or e})") from None
    return ExportInfo(path=out, sidecar=sidecar, metadata=metadata, max_plan_error_m=error)


def _max_plan_error(model: Int2PlannerModel, data: bytes, config: Int2PlannerConfig) -> float:
    """Largest plan difference [m] between torch and onnxruntime on two example batches."""
    session = _session(data, threads=1)
    worst = 0.0
    for b, seed in ((2, 1), (1, 2)):
        batch = example_batch(config, batch_size=b, seed=seed)
        with torch.no_grad():
            ref = model(batch, all_iterations=False).plans[-1].numpy()
        got = session.run(["plans"], {n: getattr(batch, n).numpy() for n in INPUTS})[0]
        worst = max(worst, float(np.abs(got - ref).max()) if np.isfinite(got).all() else float("inf"))
    return worst


def _session(model: bytes | str, threads: int) -> Any:
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.log_severity_level = 3  # errors only
    # idle threads sleep instead of spinning: on a shared machine (or beside SUMO in a simulation
    # process) spinning takes cores from others, and measured no faster (2 threads, busy machine)
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])


def read_metadata(path: Path | str) -> dict[str, Any]:
    """The ``int2planner.*`` metadata of an exported file (JSON values decoded); {} if it has
    none. Raises :class:`InputError` when the file is not an ONNX model."""
    import onnx

    try:
        proto = onnx.load(str(path), load_external_data=False)
    except Exception as e:  # protobuf's DecodeError, OSError...
        raise InputError(f"{path}: not a readable ONNX model ({type(e).__name__})") from None
    return _decode(proto.metadata_props)


def _decode(props: Any) -> dict[str, Any]:
    items = props.items() if isinstance(props, dict) else ((p.key, p.value) for p in props)
    meta: dict[str, Any] = {}
    for key, value in items:
        if not key.startswith("int2planner."):
            continue
        try:
            meta[key.removeprefix("int2planner.")] = json.loads(value)
        except ValueError:
            meta[key.removeprefix("int2planner.")] = value
    return meta


def _config_difference(meta: dict[str, Any], config: Int2PlannerConfig) -> str | None:
    """None when the exported network is ``config``'s, else the first differing key."""
    try:
        exported = _network_config(Int2PlannerConfig.from_dict(meta["config"]))
    except (KeyError, TypeError, ValueError) as e:
        return f"unreadable config ({e})"
    want = _network_config(config)
    for part in ("features", "model"):
        for key in sorted(set(want[part]) | set(exported[part])):
            a, b = exported[part].get(key), want[part].get(key)
            if a != b:
                return f"{part}.{key} = {a!r}, the checkpoint has {b!r}"
    return None


def check_export(meta: dict[str, Any], config: Int2PlannerConfig, path: Path | str) -> None:
    """:class:`InputError` unless ``meta`` (:func:`read_metadata`) describes an export of a
    network with ``config``."""
    if meta.get("format") != FORMAT:
        raise InputError(f"{path}: not an int2planner ONNX export (no {FORMAT} metadata)")
    diff = _config_difference(meta, config)
    if diff is not None:
        raise InputError(f"{path}: exported from a model of another config ({diff})")
    if list(meta.get("inputs", [])) != list(INPUTS) or list(meta.get("outputs", [])) != list(
        output_names(config)
    ):
        raise InputError(f"{path}: inputs / outputs are not those of this version's export")


def _cache_path(folder: Path, weights_sha: str, bundled: bool) -> Path:
    """``RUN/model.onnx`` where the run folder can be written, else a file in the temp dir keyed
    by the weights (also for the bundled checkpoint: nothing is written into the package)."""
    if not bundled and os.access(folder, os.W_OK):
        return folder / ONNX_FILE
    user = getattr(os, "getuid", lambda: "")()  # one cache per user in a shared temp dir
    root = Path(tempfile.gettempdir()) / f"int2planner-onnx-{user}"
    return root / f"{weights_sha[:16]}-{code_hash()}" / ONNX_FILE


def _fresh(path: Path, config: Int2PlannerConfig, weights_sha: str) -> bool:
    if not path.is_file():
        return False
    try:
        meta = read_metadata(path)
        check_export(meta, config, path)
    except InputError:
        return False
    return meta.get("weights_sha256") == weights_sha and meta.get("code") == code_hash()


def ensure_export(checkpoint: Path | str, loaded: LoadedModel, bundled: bool = False) -> Path:
    """The cached export of ``checkpoint`` (its folder's ``model.onnx``, or one in the temp dir),
    made now when missing or stale (other weights, config or network code)."""
    weights = weights_path(checkpoint)
    sha = file_sha256(weights)
    path = _cache_path(weights.parent, sha, bundled)
    if _fresh(path, loaded.config, sha):
        return path
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--runtime onnx: cannot create the export cache {path.parent} ({e})") from None
    try:
        export_onnx(loaded, path, weights_sha256=sha)
    except InputError as e:
        raise InputError(f"--runtime onnx: cannot write the export cache ({e})") from None
    return path


def export_checkpoint(checkpoint: Path | str, out: Path | str) -> ExportInfo:
    """``int2planner export``: load ``checkpoint`` (a run folder) and export it to ``out``."""
    out = Path(out)
    _check_writable(out)  # before loading and tracing (tens of seconds)
    loaded = load_model(checkpoint)
    return export_onnx(loaded, out, weights_sha256=file_sha256(weights_path(checkpoint)))


class OnnxModel:
    """An exported network run by onnxruntime (CPU provider) in place of the torch module.

    Called with a :class:`FeatureBatch`, it returns an :class:`Int2PlannerOutput` holding the
    last iteration only (one-element lists, so ``out.plans[-1]`` reads as for the module).
    ``threads``: onnxruntime's intra-op threads (default: torch's setting now).
    """

    def __init__(
        self,
        path: Path | str,
        config: Int2PlannerConfig,
        threads: int | None = None,
        weights_sha256: str | None = None,
    ):
        require_onnx()
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"--onnx {self.path}: no such file")
        meta = read_metadata(self.path)
        check_export(meta, config, self.path)
        if weights_sha256 is not None and meta.get("weights_sha256") != weights_sha256:
            raise InputError(f"{self.path}: exported from other weights than --checkpoint's")
        self.config = config
        self.metadata = meta
        self.threads = int(threads or torch.get_num_threads())
        try:
            self.session = _session(str(self.path), self.threads)
        except Exception as e:  # onnxruntime's InvalidGraph, Fail...
            raise InputError(f"{self.path}: onnxruntime cannot load it ({str(e).splitlines()[0]})") from None
        self.outputs = tuple(o.name for o in self.session.get_outputs())
        missing = set(INPUTS) - {i.name for i in self.session.get_inputs()}
        if self.outputs != output_names(config) or missing:
            raise InputError(f"{self.path}: its graph's inputs / outputs differ from its metadata")

    def run(self, batch: FeatureBatch) -> dict[str, np.ndarray]:
        """The raw outputs by name; agent rows as in ``batch`` (a lone ego is padded here)."""
        feeds = {n: getattr(batch, n).detach().cpu().numpy() for n in INPUTS}
        rows = feeds["agents"].shape[1]
        if rows < 2:  # the graph has at least two agent rows: add an invalid one
            for n in _AGENT_INPUTS:
                a = feeds[n]
                feeds[n] = np.concatenate([a, np.zeros((a.shape[0], 2 - rows, *a.shape[2:]), a.dtype)], 1)
        res = dict(zip(self.outputs, self.session.run(list(self.outputs), feeds)))
        for n in ("predictions", "prediction_logits"):
            if n in res:
                res[n] = res[n][:, : max(rows - 1, 0)]
        return res

    def __call__(self, batch: FeatureBatch) -> Int2PlannerOutput:
        res = self.run(batch)
        predict = "predictions" in res and batch.agents.shape[1] > 1

        def one(name: str) -> list[torch.Tensor]:
            return [torch.from_numpy(res[name])]

        return Int2PlannerOutput(
            plans=one("plans"),
            plan_logits=one("plan_logits"),
            predictions=one("predictions") if predict else None,
            prediction_logits=one("prediction_logits") if predict else None,
            plan_velocities=one("plan_velocities") if "plan_velocities" in res else None,
        )


__all__ = [
    "FORMAT",
    "INPUTS",
    "OUTPUTS",
    "RUNTIMES",
    "ExportInfo",
    "OnnxModel",
    "check_export",
    "ensure_export",
    "example_batch",
    "export_checkpoint",
    "export_onnx",
    "output_names",
    "read_metadata",
]
