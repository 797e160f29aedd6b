"""Training-time augmentation against the ego-state shortcut of imitation planners.

Two remedies of PlanTF (Cheng et al., ICRA 2024): state dropout (:func:`ego_state_dropout`, on
feature batches) and state perturbation (:func:`perturb_ego_state`, on scenarios, before the
features are built, so that history, map, route and targets all follow the moved ego).

``drop_ego_state`` is PlanTF's state dropout (Cheng et al., ICRA 2024) on this model's inputs: the
ego's past states and its present velocity are hidden, only its present pose (the frame's origin)
and size remain, so the plan has to come from the scene (route, lanes, lights, other agents)
rather than from extrapolating the ego's own motion. Measured on the grid-trained checkpoint
(scripts/diagnose_closed_loop.py, docs/results.md): its closed-loop plans keep whatever speed the
ego has (plan speed = 0.98 x ego speed + 0.01 m/s), so a slow or stopped ego stays slow.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from int2planner.features.batch import FeatureBatch
from int2planner.features.builder import EGO_ROW
from int2planner.features.columns import AgentFeature
from int2planner.geometry import wrap_angle
from int2planner.scenario.containers import Scenario
from int2planner.scenario.types import AgentState


def drop_ego_state(batch: FeatureBatch, which: torch.Tensor) -> FeatureBatch:
    """A copy of ``batch`` with the ego's history and present velocity hidden in the samples
    where ``which`` (B,) bool is True (the present step stays valid: pose, size, type)."""
    if not bool(which.any()):
        return batch
    agents = batch.agents.clone()
    mask = batch.agents_mask.clone()
    rows = which.nonzero()[:, 0]
    mask[rows, EGO_ROW, :-1] = False
    agents[rows, EGO_ROW, :-1] = 0.0
    agents[rows, EGO_ROW, -1, AgentFeature.VX] = 0.0
    agents[rows, EGO_ROW, -1, AgentFeature.VY] = 0.0
    return replace(batch, agents=agents, agents_mask=mask)


def ego_state_dropout(batch: FeatureBatch, p: float, generator: torch.Generator) -> FeatureBatch:
    """:func:`drop_ego_state` on each sample with probability ``p``."""
    if p <= 0:
        return batch
    which = torch.rand(batch.batch_size, generator=generator) < p
    return drop_ego_state(batch, which.to(batch.agents.device))


@dataclass(frozen=True)
class StatePerturbation:
    """PlanTF's state perturbation (Cheng et al., ICRA 2024) at the scenario level.

    With probability ``p`` a training sample's ego is moved off its logged state: its present
    pose (and, rigidly with it, its history and velocities) is shifted by U(-``lateral_m``,
    ``lateral_m``) across and U(-``longitudinal_m``, ``longitudinal_m``) along its heading and
    turned by U(-``heading_rad``, ``heading_rad``) about its present position. The target
    future starts from the perturbed pose and blends back into the logged one over
    ``recover_s`` (a smoothstep), so the model learns to return to where the expert drove
    instead of extrapolating a pose error, which it does not see in logged data alone.
    """

    p: float = 0.0
    lateral_m: float = 1.0
    longitudinal_m: float = 1.0
    heading_rad: float = 0.15
    recover_s: float = 3.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.p <= 1.0:
            raise ValueError(f"state perturbation p {self.p}: expected a probability")
        if min(self.lateral_m, self.longitudinal_m, self.heading_rad) < 0 or self.recover_s <= 0:
            raise ValueError("state perturbation: ranges must be >= 0 and recover_s > 0")


def _rigid(xy: np.ndarray, heading: np.ndarray, pivot: np.ndarray, turn: float, shift: np.ndarray):
    """Points (..., 2) and headings (...) turned by ``turn`` [rad] about ``pivot`` (2,), then
    shifted by ``shift`` (2,) [m] (global frame)."""
    c, s = np.cos(turn), np.sin(turn)
    d = xy - pivot
    out = np.stack([c * d[..., 0] - s * d[..., 1], s * d[..., 0] + c * d[..., 1]], axis=-1)
    return out + pivot + shift, heading + turn


def perturb_ego_state(
    scenario: Scenario, rng: np.random.Generator, cfg: StatePerturbation, t0: int | None = None
) -> Scenario:
    """A copy of ``scenario`` whose ego state at ``t0`` (default: the current step) is perturbed
    as :class:`StatePerturbation` says (with probability ``cfg.p``; else ``scenario`` itself)."""
    if cfg.p <= 0 or rng.random() >= cfg.p:
        return scenario
    a = scenario.agents
    t0 = scenario.current_index if t0 is None else int(t0)
    e = scenario.ego_index
    st = a.states[e].copy()  # (T, S)
    h0 = float(st[t0, AgentState.HEADING])
    lon = rng.uniform(-cfg.longitudinal_m, cfg.longitudinal_m)
    lat = rng.uniform(-cfg.lateral_m, cfg.lateral_m)
    turn = rng.uniform(-cfg.heading_rad, cfg.heading_rad)
    shift = np.array([lon * np.cos(h0) - lat * np.sin(h0), lon * np.sin(h0) + lat * np.cos(h0)])
    pivot = st[t0, AgentState.X : AgentState.Y + 1].copy()
    xy = st[:, AgentState.X : AgentState.Y + 1]
    new_xy, new_h = _rigid(xy, st[:, AgentState.HEADING], pivot, turn, shift)
    # weight 1 up to t0 (a rigid move of the past), a smoothstep down to 0 over recover_s after
    k = np.arange(a.num_steps) - t0
    u = np.clip(k * scenario.dt / cfg.recover_s, 0.0, 1.0)
    w = np.where(k <= 0, 1.0, 1.0 - u * u * (3.0 - 2.0 * u))
    st[:, AgentState.X : AgentState.Y + 1] = xy + w[:, None] * (new_xy - xy)
    h = st[:, AgentState.HEADING]
    st[:, AgentState.HEADING] = wrap_angle(h + w * (new_h - h))
    c, s = np.cos(w * turn), np.sin(w * turn)
    vx, vy = st[:, AgentState.VX].copy(), st[:, AgentState.VY].copy()
    st[:, AgentState.VX], st[:, AgentState.VY] = c * vx - s * vy, s * vx + c * vy
    states = a.states.copy()
    states[e] = st
    return replace(scenario, agents=replace(a, states=states))
