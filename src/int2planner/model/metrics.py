"""Open-loop displacement metrics of a batch [m]: per-sample / per-agent values, to be averaged."""

from __future__ import annotations

import torch

from int2planner.features.batch import FeatureBatch
from int2planner.features.builder import EGO_ROW
from int2planner.features.columns import AgentFeature
from int2planner.model.loss import last_valid_index
from int2planner.model.network import Int2PlannerOutput

DT_S = 0.1


def _ade_fde(traj: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """traj, gt (..., Tf, 2), valid (..., Tf) -> ADE (...,) over valid steps, FDE (...,) at the
    last valid step."""
    err = torch.linalg.norm(traj - gt, dim=-1)  # (..., Tf)
    vf = valid.float()
    ade = (err * vf).sum(-1) / vf.sum(-1).clamp(min=1)
    fde = torch.gather(err, -1, last_valid_index(valid)[..., None]).squeeze(-1)
    return ade, fde


def open_loop_metrics(
    output: Int2PlannerOutput, batch: FeatureBatch, top_k: int = 6
) -> dict[str, torch.Tensor]:
    """Values to average (each a 1-D tensor):

    - ``plan_ade``, ``plan_fde`` (B,): the most confident plan of the last iteration vs the ego's
      ground truth;
    - ``cv_ade`` (B,): a constant-velocity ego (its velocity at t0) as a reference;
    - ``pred_minade6``, ``pred_minfde6`` (n,): over the ``top_k`` most confident modes, for valid
      agents with a ground-truth future (empty without predictions).
    """
    if batch.future_xy is None or batch.future_valid is None:
        raise ValueError("open_loop_metrics: the batch has no ground truth")
    gt, valid = batch.future_xy, batch.future_valid
    ego_gt, ego_valid = gt[:, EGO_ROW], valid[:, EGO_ROW]
    has = ego_valid.any(-1)
    plan_ade, plan_fde = _ade_fde(output.best_plan, ego_gt, ego_valid)
    Tf = gt.shape[2]
    t = torch.arange(1, Tf + 1, device=gt.device, dtype=gt.dtype) * DT_S  # (Tf,) [s]
    v = batch.agents[:, EGO_ROW, -1, AgentFeature.VX : AgentFeature.VY + 1]  # (B, 2) [m/s]
    cv = v[:, None, :] * t[None, :, None]  # (B, Tf, 2)
    cv_ade, _ = _ade_fde(cv, ego_gt, ego_valid)
    out = {"plan_ade": plan_ade[has], "plan_fde": plan_fde[has], "cv_ade": cv_ade[has]}
    empty = gt.new_zeros(0)
    out["pred_minade6"], out["pred_minfde6"] = empty, empty
    if output.predictions is not None and output.prediction_logits is not None:
        a_valid = valid[:, EGO_ROW + 1 :]
        sel = batch.agents_valid[:, EGO_ROW + 1 :] & a_valid.any(-1)  # (B, A')
        if sel.any():
            preds = output.predictions[-1][sel]  # (n, M, Tf, 2)
            logits = output.prediction_logits[-1][sel]  # (n, M)
            k = min(top_k, preds.shape[1])
            top = logits.topk(k, dim=-1).indices  # (n, k)
            preds = torch.gather(preds, 1, top[..., None, None].expand(-1, -1, *preds.shape[2:]))
            a_gt, av = gt[:, EGO_ROW + 1 :][sel], a_valid[sel]
            ade, fde = _ade_fde(preds, a_gt[:, None], av[:, None].expand(-1, k, -1))  # (n, k)
            out["pred_minade6"], out["pred_minfde6"] = ade.min(-1).values, fde.min(-1).values
    return out
