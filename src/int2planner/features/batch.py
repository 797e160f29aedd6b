"""Batches of features as torch tensors, with padding masks; trimmed to the largest valid count."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
import torch

from int2planner.features.builder import PlannerFeatures, PlannerTargets


@dataclass(frozen=True)
class FeatureBatch:
    """:class:`PlannerFeatures` of ``B`` samples stacked on a leading axis (shapes as there, with
    ``B`` in front; ``A``, ``Pm``, ``Pr`` trimmed to the batch's largest valid count), plus the
    ground truth when training: ``future_xy`` (B, A, Tf, 2), ``future_valid`` (B, A, Tf).

    Masks (bool): ``agents_mask`` (B, A, Th), ``agents_valid`` (B, A), ``map_mask`` (B, Pm, Np),
    ``route_mask`` (B, Pr, Np), ``ego_intention_valid`` (B, Nq). ``origin`` stays float64.
    """

    agents: torch.Tensor
    agents_mask: torch.Tensor
    agents_valid: torch.Tensor
    agent_types: torch.Tensor
    agent_pose: torch.Tensor
    agent_index: torch.Tensor
    map_polylines: torch.Tensor
    map_mask: torch.Tensor
    route_polylines: torch.Tensor
    route_mask: torch.Tensor
    ego_intention: torch.Tensor
    ego_intention_valid: torch.Tensor
    agent_intention: torch.Tensor
    origin: torch.Tensor
    future_xy: torch.Tensor | None = None
    future_valid: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        return int(self.agents.shape[0])

    @property
    def has_targets(self) -> bool:
        return self.future_xy is not None and self.future_valid is not None

    @property
    def map_valid(self) -> torch.Tensor:
        """(B, Pm) polylines with at least one valid point."""
        return self.map_mask.any(-1)

    @property
    def route_valid(self) -> torch.Tensor:
        """(B, Pr) route polylines with at least one valid point."""
        return self.route_mask.any(-1)

    def to(self, device: torch.device | str) -> FeatureBatch:
        return replace(
            self,
            **{
                f.name: getattr(self, f.name).to(device)
                for f in fields(self)
                if isinstance(getattr(self, f.name), torch.Tensor)
            },
        )


_AGENT_AXIS = (
    "agents",
    "agents_mask",
    "agents_valid",
    "agent_types",
    "agent_pose",
    "agent_index",
    "agent_intention",
)
_MAP_AXIS = ("map_polylines", "map_mask")
_ROUTE_AXIS = ("route_polylines", "route_mask")


def collate(
    samples: list[PlannerFeatures] | list[tuple[PlannerFeatures, PlannerTargets]], trim: bool = True
) -> FeatureBatch:
    """Stack samples (features, or (features, targets) pairs) into a :class:`FeatureBatch`.

    With ``trim``, the agent, map and route axes are cut to the largest valid count in the batch
    (valid elements are packed first, so nothing valid is lost).
    """
    if not samples:
        raise ValueError("collate: no samples")
    if isinstance(samples[0], tuple):
        feats = [s[0] for s in samples]  # type: ignore[index]
        targets: list[PlannerTargets] | None = [s[1] for s in samples]  # type: ignore[index]
    else:
        feats = list(samples)  # type: ignore[arg-type]
        targets = None
    arrays = {f.name: np.stack([getattr(x, f.name) for x in feats]) for f in fields(PlannerFeatures)}
    if targets is not None:
        arrays["future_xy"] = np.stack([t.future_xy for t in targets])
        arrays["future_valid"] = np.stack([t.future_valid for t in targets])
    if trim:
        na = max(1, int(arrays["agents_valid"].sum(1).max()))
        nm = max(1, int(arrays["map_mask"].any(-1).sum(1).max()))
        nr = max(1, int(arrays["route_mask"].any(-1).sum(1).max()))
        for name in (*_AGENT_AXIS, "future_xy", "future_valid"):
            if name in arrays:
                arrays[name] = arrays[name][:, :na]
        for name in _MAP_AXIS:
            arrays[name] = arrays[name][:, :nm]
        for name in _ROUTE_AXIS:
            arrays[name] = arrays[name][:, :nr]
    return FeatureBatch(**{k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in arrays.items()})
