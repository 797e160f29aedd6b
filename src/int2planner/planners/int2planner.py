"""The learned planner: a trained Int2Planner behind the :class:`Planner` interface.

Features come from the same :class:`FeatureBuilder` as in training; the most confident plan is
returned in the global frame, and everything the model produced stays on :attr:`last` for
inspection (all modes, their confidences, the intention points, the predictions).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from int2planner.errors import InputError
from int2planner.features.augment import drop_ego_state
from int2planner.features.batch import collate
from int2planner.features.builder import EGO_ROW, FeatureBuilder, PlannerFeatures
from int2planner.geometry import from_frame, rotate_from_frame, wrap_angle
from int2planner.model.io import LoadedModel, load_model
from int2planner.planners.base import (
    HISTORY_STEPS,
    Planner,
    PlannerInitialization,
    PlannerInput,
    Predictions,
    Trajectory,
)
from int2planner.scenario.containers import AgentTracks, TrafficLights
from int2planner.scenario.types import AgentState, AgentType

if TYPE_CHECKING:
    from int2planner.model.onnx import OnnxModel

# The checkpoint shipped with the package (how it was trained: weights/README.md). Planner name
# ``int2planner`` loads it unless ``--checkpoint`` is given.
DEFAULT_CHECKPOINT = Path(__file__).parent / "weights" / "int2planner-cpu-grid"


@dataclass(frozen=True)
class Int2PlannerOutputs:
    """One step's model outputs, numpy, global frame [m] unless said.

    - ``plans``: (Nq, Tf, 2) every ego mode; ``plan_scores``: (Nq,) softmax confidences (0 on
      padded intention points); ``best``: index of the returned plan;
    - ``ego_intention``: (Nq, 2) the intention points, ``ego_intention_valid``: (Nq,) bool;
    - ``predictions``: (A', M, Tf, 2) other agents' modes or None; ``prediction_scores``: (A', M);
      ``prediction_agents``: (A',) rows of the PlannerInput history they belong to;
    - ``plan_velocities``: (Nq, Tf, 2) [m/s] the plans' analytic velocities (models with a
      trajectory basis) or None;
    - ``features``: the model inputs (ego frame) they were computed from.
    """

    plans: np.ndarray
    plan_scores: np.ndarray
    best: int
    ego_intention: np.ndarray
    ego_intention_valid: np.ndarray
    predictions: np.ndarray | None
    prediction_scores: np.ndarray | None
    prediction_agents: np.ndarray
    features: PlannerFeatures
    plan_velocities: np.ndarray | None = None


HEADING_BASELINE_M = 1.0
HEADING_MIN_SPEED = 0.5  # [m/s] below this a plan's heading is held, not read from its velocity


def plan_to_trajectory(
    plan_xy: np.ndarray, origin: np.ndarray, velocity: np.ndarray | None = None
) -> Trajectory:
    """A global plan (Tf, 2) from the present pose ``origin`` (3,) -> :class:`Trajectory`.

    With the plan's analytic ``velocity`` (Tf, 2) [m/s] (a B-spline model) the headings are its
    direction wherever the plan moves forwards faster than ``HEADING_MIN_SPEED``, else the
    previous heading is held (from the present one). Without it (free-point models) headings
    follow the direction of motion over a baseline of ``HEADING_BASELINE_M`` of path and stay at
    the present heading until the plan has moved that far: regressed points jitter by
    centimetres, which would make headings from 0.1 s steps random while the ego stands or creeps.
    Either way the tracker fits the poses again (:mod:`int2planner.dynamics.reference`).
    """
    xy = plan_xy.astype(np.float64)
    if velocity is not None:
        heading = np.empty(len(xy))
        prev = float(origin[2])
        for k, (vx, vy) in enumerate(velocity.astype(np.float64)):
            fwd = vx * np.cos(prev) + vy * np.sin(prev)
            if np.hypot(vx, vy) >= HEADING_MIN_SPEED and fwd > 0:
                prev = float(np.arctan2(vy, vx))
            heading[k] = prev
        return Trajectory(np.concatenate([xy, wrap_angle(heading)[:, None]], axis=1))
    pts = np.concatenate([origin[None, :2], xy])  # (Tf + 1, 2)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    back = np.clip(np.searchsorted(s, s - HEADING_BASELINE_M, side="right") - 1, 0, None)
    d = pts - pts[back]
    heading = np.arctan2(d[:, 1], d[:, 0])
    near = np.linalg.norm(pts - origin[None, :2], axis=1) < HEADING_BASELINE_M
    heading = np.where(near | (np.linalg.norm(d, axis=1) < 1e-6), float(origin[2]), heading)
    return Trajectory(np.concatenate([xy, wrap_angle(heading[1:])[:, None]], axis=1))


EGO_STATES = ("full", "dropped", "standstill")
STANDSTILL_SPEED = 0.5  # [m/s] below this present speed, ego_state "standstill" hides the ego state
PLANNER_SETTINGS = "planner.json"  # inference settings that travel with a run folder's weights


def _planner_settings(checkpoint: Path) -> dict:
    """``planner.json`` of a run folder (e.g. ``{"ego_state": "dropped"}``), {} if absent."""
    f = (checkpoint if checkpoint.is_dir() else checkpoint.parent) / PLANNER_SETTINGS
    if not f.is_file():
        return {}
    try:
        d = json.loads(f.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"{f}: unreadable planner settings ({e})") from None
    if not isinstance(d, dict) or set(d) - {"ego_state"}:
        raise InputError(f"{f}: expected an object with the key ego_state")
    return d


def _present_speed(planner_input: PlannerInput) -> float:
    """The ego's present speed [m/s] in ``planner_input``."""
    s = planner_input.history.states[planner_input.ego_index, -1]
    return float(np.hypot(s[AgentState.VX], s[AgentState.VY]))


def _warm_up_input(init: PlannerInitialization) -> PlannerInput:
    """A one-agent :class:`PlannerInput`: the ego standing at the start of its route."""
    m = init.map
    pts = m.centerline[int(init.route.primary[0])][:, :2]
    d = pts[-1] - pts[0] if len(pts) > 1 else np.array([1.0, 0.0])
    states = np.zeros((1, HISTORY_STEPS, len(AgentState)))
    states[0, :, AgentState.X : AgentState.Y + 1] = pts[0]
    states[0, :, AgentState.HEADING] = np.arctan2(d[1], d[0])
    history = AgentTracks(
        ids=np.array(["ego"]),
        types=np.array([AgentType.CAR], np.int8),
        length=np.array([4.5], np.float32),
        width=np.array([1.9], np.float32),
        states=states,
        valid=np.ones((1, HISTORY_STEPS), bool),
    )
    lights = TrafficLights(np.zeros(0, np.int32), np.zeros((0, 1), np.int8))
    return PlannerInput(history=history, ego_index=0, traffic_lights=lights)


RUNTIMES = ("torch", "onnx")  # --runtime of evaluate and simulate


def _onnx_session(checkpoint: Path | str, loaded: LoadedModel, onnx: Path | str | None) -> OnnxModel:
    """The onnxruntime session of ``checkpoint``: from the export ``onnx``, or from the cached
    export (made now when missing or stale)."""
    from int2planner.model.onnx import OnnxModel, ensure_export, file_sha256, weights_path

    weights = weights_path(checkpoint)
    bundled = weights.resolve().parent == DEFAULT_CHECKPOINT.resolve()  # never written into
    path = ensure_export(checkpoint, loaded, bundled=bundled) if onnx is None else Path(onnx)
    return OnnxModel(path, loaded.config, weights_sha256=file_sha256(weights))


class Int2Planner(Planner):
    """Int2Planner from a run folder (``model.safetensors``, ``config.json``, ``intentions.npz``)."""

    name = "int2planner"
    needs_route = True

    def __init__(
        self,
        checkpoint: Path | str,
        device: str = "cpu",
        output_iteration: int | None = None,
        ego_state: str | None = None,
        runtime: str = "torch",
        onnx: Path | str | None = None,
    ):
        """``output_iteration``: plan and predict with decoder iteration k (1-based) instead of the
        last one, K (the paper's "output of the k-th layer" ablation). ``ego_state``: ``full`` or
        ``dropped`` (the ego's history and speed hidden, as in training with ``--ego-dropout``) or
        ``standstill`` (hidden only while the ego's present speed is below ``STANDSTILL_SPEED``: a
        model given its own standing state plans the logged "wait, then go", replanned forever;
        docs/closed_loop.md); default: the run folder's ``planner.json`` if it has one, else ``full``.

        ``runtime``: ``torch`` (the module) or ``onnx``: the same features, the network run by
        onnxruntime on the CPU (:class:`~int2planner.model.onnx.OnnxModel`, torch's thread count)
        from the export ``onnx`` (checked against the checkpoint's config and weights), by default
        one made now and cached (``RUN/model.onnx``; the temp dir for the bundled checkpoint)."""
        if runtime not in RUNTIMES:
            raise InputError(f"--runtime {runtime}: expected one of {', '.join(RUNTIMES)}")
        if runtime != "onnx" and onnx is not None:
            raise InputError("--onnx: give --runtime onnx too")
        if runtime == "onnx" and str(device) != "cpu":
            raise InputError(f"--runtime onnx runs on the CPU, not {device}")
        loaded = load_model(checkpoint, map_location=device)
        settings = _planner_settings(Path(checkpoint))
        self.ego_state = ego_state or str(settings.get("ego_state", "full"))
        if self.ego_state not in EGO_STATES:
            raise InputError(f"ego_state {self.ego_state!r}: expected one of {', '.join(EGO_STATES)}")
        self.runtime = runtime
        self.session: OnnxModel | None = None
        if runtime == "onnx":
            self.session = _onnx_session(checkpoint, loaded, onnx)
        self.model = loaded.model.to(device).eval()
        self.config = loaded.config
        self.output_iteration: int | None = None
        self.use_iteration(output_iteration)
        self.intentions = loaded.intentions
        self.device = device
        self.builder = FeatureBuilder(self.config.features, self.intentions)
        self._init: PlannerInitialization | None = None
        self.last: Int2PlannerOutputs | None = None
        self._last_ids: np.ndarray | None = None

    def use_iteration(self, k: int | None) -> None:
        """Output decoder iteration ``k`` (1..K) from now on; None: the last one."""
        k_max = self.config.model.iterations
        if k is not None and not 1 <= k <= k_max:
            raise InputError(f"--iteration {k}: this model has decoder iterations 1..{k_max}")
        if k is not None and k != k_max and self.session is not None:
            raise InputError(f"--iteration {k}: --runtime onnx runs the last iteration ({k_max}) only")
        self.output_iteration = k

    def initialize(self, initialization: PlannerInitialization) -> None:
        """Keeps the map and route and does the one-off work here, not in the first planning
        step: the map's segmentation (cached per map) and a warm-up call of the model (torch's
        first call allocates and picks kernels; 2 s on a busy 2-core machine)."""
        self._init = initialization
        self.infer(_warm_up_input(initialization))
        self.last = None

    @torch.inference_mode()
    def infer(self, planner_input: PlannerInput) -> Int2PlannerOutputs:
        """Run the model on one input; global-frame outputs (also kept on :attr:`last`)."""
        if self._init is None:
            raise RuntimeError("Int2Planner.compute_trajectory called before initialize")
        feats = self.builder.build(self._init, planner_input)
        batch = collate([feats]).to(self.device)
        if self.ego_state == "dropped" or (
            self.ego_state == "standstill" and _present_speed(planner_input) < STANDSTILL_SPEED
        ):
            batch = drop_ego_state(batch, torch.ones(1, dtype=torch.bool, device=self.device))
        k = self.output_iteration
        if self.session is not None:  # the last iteration only (use_iteration allows no other)
            out = self.session(batch)
        else:
            out = self.model(batch, all_iterations=k is not None)
        it = -1 if k is None or self.session is not None else k - 1
        origin = feats.origin
        plans = out.plans[it][0].cpu().numpy()  # (Nq, Tf, 2) ego frame
        scores = torch.softmax(out.plan_logits[it][0], -1).cpu().numpy()
        preds = pred_scores = None
        n_rows = int(batch.agents.shape[1])
        agents = feats.agent_index[EGO_ROW + 1 : n_rows]
        if out.predictions is not None and out.prediction_logits is not None:
            preds = from_frame(out.predictions[it][0].cpu().numpy().astype(np.float64), origin)
            pred_scores = torch.softmax(out.prediction_logits[it][0], -1).cpu().numpy()
            real = agents >= 0
            preds, pred_scores, agents = preds[real], pred_scores[real], agents[real]
        vel = None
        if out.plan_velocities is not None:
            vel = rotate_from_frame(out.plan_velocities[it][0].cpu().numpy().astype(np.float64), origin[2])
        result = Int2PlannerOutputs(
            plans=from_frame(plans.astype(np.float64), origin),
            plan_scores=scores,
            best=int(np.argmax(scores)),
            ego_intention=from_frame(feats.ego_intention.astype(np.float64), origin),
            ego_intention_valid=feats.ego_intention_valid,
            predictions=preds,
            prediction_scores=pred_scores,
            prediction_agents=agents,
            features=feats,
            plan_velocities=vel,
        )
        self.last = result
        self._last_ids = planner_input.history.ids
        return result

    def last_predictions(self) -> Predictions | None:
        """The other agents' modes of the last step (global frame), with softmax scores."""
        r = self.last
        if r is None or r.predictions is None or r.prediction_scores is None or self._last_ids is None:
            return None
        return Predictions(
            agent_ids=self._last_ids[r.prediction_agents],
            trajectories=r.predictions,
            scores=r.prediction_scores,
        )

    def compute_trajectory(self, planner_input: PlannerInput) -> Trajectory:
        result = self.infer(planner_input)
        vel = None if result.plan_velocities is None else result.plan_velocities[result.best]
        return plan_to_trajectory(result.plans[result.best], result.features.origin, vel)
