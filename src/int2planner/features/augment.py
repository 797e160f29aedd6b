"""Training-time augmentation against the ego-state shortcut of imitation planners.

``drop_ego_state`` is PlanTF's state dropout (Cheng et al., ICRA 2024) on this model's inputs: the
ego's past states and its present velocity are hidden, only its present pose (the frame's origin)
and size remain, so the plan has to come from the scene (route, lanes, lights, other agents)
rather than from extrapolating the ego's own motion. Measured on the grid-trained checkpoint
(scripts/diagnose_closed_loop.py, docs/results.md): its closed-loop plans keep whatever speed the
ego has (plan speed = 0.98 x ego speed + 0.01 m/s), so a slow or stopped ego stays slow.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from int2planner.features.batch import FeatureBatch
from int2planner.features.builder import EGO_ROW
from int2planner.features.columns import AgentFeature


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
