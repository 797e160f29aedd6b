"""The paper's loss: per iteration, L1 on the mode whose intention point is nearest the ground-truth
endpoint plus cross-entropy on the confidences with that mode as the target, for the plans and for
the predictions of valid agents; the total is the mean over the ``K`` iterations."""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812 (the universal spelling)

from int2planner.features.batch import FeatureBatch
from int2planner.features.builder import EGO_ROW
from int2planner.model.config import LossConfig
from int2planner.model.network import Int2PlannerOutput


def last_valid_index(valid: torch.Tensor) -> torch.Tensor:
    """(...,) index of the last True along the last axis of ``valid`` (..., T); 0 when none."""
    T = valid.shape[-1]
    steps = torch.arange(T, device=valid.device).expand_as(valid)
    return torch.where(valid, steps, -1).amax(-1).clamp(min=0)


def gt_endpoints(future_xy: torch.Tensor, future_valid: torch.Tensor) -> torch.Tensor:
    """(..., 2) the last valid future position of (..., Tf, 2) ground truth."""
    idx = last_valid_index(future_valid)
    return torch.gather(future_xy, -2, idx[..., None, None].expand(*idx.shape, 1, 2)).squeeze(-2)


def positive_modes(
    intentions: torch.Tensor, valid: torch.Tensor | None, endpoint: torch.Tensor
) -> torch.Tensor:
    """(...,) index of the intention point (..., Q, 2) nearest the endpoint (..., 2); invalid
    points (..., Q) never win."""
    d2 = ((intentions - endpoint[..., None, :]) ** 2).sum(-1)  # (..., Q)
    if valid is not None:
        d2 = d2.masked_fill(~valid, float("inf"))
    return d2.argmin(-1)


def _l1_of_mode(
    traj: torch.Tensor, pos: torch.Tensor, gt: torch.Tensor, gt_valid: torch.Tensor
) -> torch.Tensor:
    """(N,) L1 [m] (x + y, mean over valid steps) of mode ``pos`` (N,) of ``traj`` (N, Q, Tf, 2)."""
    chosen = traj[torch.arange(len(pos), device=traj.device), pos]  # (N, Tf, 2)
    err = (chosen - gt).abs().sum(-1) * gt_valid  # (N, Tf)
    return err.sum(-1) / gt_valid.sum(-1).clamp(min=1)


def int2planner_loss(
    output: Int2PlannerOutput, batch: FeatureBatch, weights: LossConfig | None = None
) -> dict[str, torch.Tensor]:
    """Loss terms (scalars): ``loss`` (the total), ``plan_reg``, ``plan_cls``, ``pred_reg``,
    ``pred_cls``, each the mean over iterations."""
    fut, fut_valid = batch.future_xy, batch.future_valid
    if fut is None or fut_valid is None:
        raise ValueError("int2planner_loss: the batch has no ground truth (future_xy / future_valid)")
    w = weights or LossConfig()
    fut_valid_f = fut_valid.float()
    # Ego: the ego is valid throughout a recorded future (rows without any future are skipped).
    ego_gt, ego_valid = fut[:, EGO_ROW], fut_valid_f[:, EGO_ROW]  # (B, Tf, 2), (B, Tf)
    ego_has = fut_valid[:, EGO_ROW].any(-1)  # (B,)
    ego_pos = positive_modes(
        batch.ego_intention, batch.ego_intention_valid, gt_endpoints(ego_gt, fut_valid[:, EGO_ROW])
    )
    # Agents: valid rows with at least one valid future step.
    agent_has = batch.agents_valid[:, EGO_ROW + 1 :] & fut_valid[:, EGO_ROW + 1 :].any(-1)  # (B, A')
    predictions, prediction_logits = output.predictions, output.prediction_logits
    predicting = predictions is not None and prediction_logits is not None and bool(agent_has.any())
    if predicting:
        a_gt = fut[:, EGO_ROW + 1 :][agent_has]  # (n, Tf, 2)
        a_valid = fut_valid_f[:, EGO_ROW + 1 :][agent_has]
        a_int = batch.agent_intention[:, EGO_ROW + 1 :][agent_has]  # (n, M, 2)
        a_pos = positive_modes(a_int, None, gt_endpoints(a_gt, fut_valid[:, EGO_ROW + 1 :][agent_has]))
    zero = fut.new_zeros(())
    terms = {"plan_reg": zero, "plan_cls": zero, "pred_reg": zero, "pred_cls": zero}
    K = len(output.plans)
    for k in range(K):
        plans, logits = output.plans[k][ego_has], output.plan_logits[k][ego_has]
        if len(plans):
            terms["plan_reg"] = (
                terms["plan_reg"]
                + _l1_of_mode(plans, ego_pos[ego_has], ego_gt[ego_has], ego_valid[ego_has]).mean() / K
            )
            terms["plan_cls"] = terms["plan_cls"] + F.cross_entropy(logits, ego_pos[ego_has]) / K
        if predicting and predictions is not None and prediction_logits is not None:
            preds = predictions[k][agent_has]  # (n, M, Tf, 2)
            p_logits = prediction_logits[k][agent_has]  # (n, M)
            terms["pred_reg"] = terms["pred_reg"] + _l1_of_mode(preds, a_pos, a_gt, a_valid).mean() / K
            terms["pred_cls"] = terms["pred_cls"] + F.cross_entropy(p_logits, a_pos) / K
    terms["loss"] = (
        w.plan_regression * terms["plan_reg"]
        + w.plan_classification * terms["plan_cls"]
        + w.pred_regression * terms["pred_reg"]
        + w.pred_classification * terms["pred_cls"]
    )
    return terms
