"""The loss: positive mode = intention point nearest the GT endpoint; L1 + CE; mean over iterations."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch
import torch.nn.functional as F  # noqa: N812 (the universal spelling)

from int2planner.features.batch import FeatureBatch
from int2planner.model.loss import gt_endpoints, int2planner_loss, positive_modes
from int2planner.model.network import MASKED_LOGIT, Int2PlannerOutput

TF = 5


def _batch(num_agents: int = 3) -> FeatureBatch:
    """One sample: ego + 2 agents; the ego goes straight 10 m, agent 1 turns up to (2, 6)."""
    B, A, M = 1, num_agents, 3
    t = torch.linspace(0.2, 1.0, TF)
    fut = torch.zeros(B, A, TF, 2)
    fut[0, 0, :, 0] = 10 * t
    fut[0, 1, :, 0] = 2 * t
    fut[0, 1, :, 1] = 6 * t
    fut_valid = torch.ones(B, A, TF, dtype=torch.bool)
    ego_int = torch.tensor([[[0.0, 0.0], [4.0, 0.0], [9.0, 0.5], [10.0, 0.0]]])
    ego_valid = torch.tensor([[True, True, True, False]])  # the exact match (10, 0) is padding
    agent_int = torch.zeros(B, A, M, 2)
    agent_int[0, 1] = torch.tensor([[5.0, 0.0], [2.0, 5.0], [-3.0, 0.0]])
    agent_int[0, 2] = torch.tensor([[1.0, 1.0], [0.0, 0.0], [8.0, 8.0]])
    return FeatureBatch(
        agents=torch.zeros(B, A, 2, 3),
        agents_mask=torch.ones(B, A, 2, dtype=torch.bool),
        agents_valid=torch.tensor([[True, True, False] + [False] * (A - 3)]),
        agent_types=torch.zeros(B, A, dtype=torch.long),
        agent_pose=torch.zeros(B, A, 3),
        agent_index=torch.arange(A)[None],
        map_polylines=torch.zeros(B, 1, 2, 3),
        map_mask=torch.ones(B, 1, 2, dtype=torch.bool),
        route_polylines=torch.zeros(B, 1, 2, 3),
        route_mask=torch.ones(B, 1, 2, dtype=torch.bool),
        ego_intention=ego_int,
        ego_intention_valid=ego_valid,
        agent_intention=agent_int,
        origin=torch.zeros(B, 3, dtype=torch.float64),
        future_xy=fut,
        future_valid=fut_valid,
    )


def _perfect_output(batch: FeatureBatch, iterations: int = 1) -> Int2PlannerOutput:
    """Every mode equals the ground truth; uniform logits on the valid modes."""
    gt = batch.future_xy
    plans = gt[:, 0][:, None].expand(-1, 4, -1, -1).clone()
    preds = gt[:, 1:][:, :, None].expand(-1, -1, 3, -1, -1).clone()
    logits = torch.zeros(1, 4).masked_fill(~batch.ego_intention_valid, MASKED_LOGIT)
    return Int2PlannerOutput(
        plans=[plans.clone() for _ in range(iterations)],
        plan_logits=[logits.clone() for _ in range(iterations)],
        predictions=[preds.clone() for _ in range(iterations)],
        prediction_logits=[torch.zeros(1, 2, 3) for _ in range(iterations)],
    )


@pytest.mark.parametrize(
    ("points", "valid", "endpoint", "expected"),
    [
        ([[0, 0], [4, 0], [8, 0]], None, [7.0, 0.5], 2),
        ([[0, 0], [4, 0], [8, 0]], None, [-1.0, 0.0], 0),
        ([[0, 0], [4, 0], [8, 0]], [True, True, False], [7.0, 0.5], 1),
        ([[5, 0], [2, 5], [-3, 0]], None, [2.0, 6.0], 1),
    ],
    ids=["nearest-ahead", "behind", "padded-never-wins", "turning"],
)
def test_positive_mode_is_the_intention_point_nearest_the_endpoint(points, valid, endpoint, expected):
    pts = torch.tensor(points, dtype=torch.float32)
    v = None if valid is None else torch.tensor(valid)
    assert int(positive_modes(pts, v, torch.tensor(endpoint))) == expected


def test_endpoint_is_the_last_valid_step():
    xy = torch.arange(10, dtype=torch.float32).view(5, 2)
    valid = torch.tensor([True, True, True, False, False])
    assert gt_endpoints(xy, valid).tolist() == [4.0, 5.0]


def test_perfect_trajectories_cost_only_the_classification():
    b = _batch()
    terms = int2planner_loss(_perfect_output(b), b)
    assert float(terms["plan_reg"]) == 0.0 and float(terms["pred_reg"]) == 0.0
    assert float(terms["plan_cls"]) == pytest.approx(math.log(3), abs=1e-5)  # 3 valid ego modes
    assert float(terms["pred_cls"]) == pytest.approx(math.log(3), abs=1e-5)


def test_regression_is_l1_on_the_positive_mode_only():
    b = _batch()
    out = _perfect_output(b)
    # ego positive = mode 2 ((9, 0.5) nearest (10, 0)); agent 1 positive = mode 1 ((2, 5))
    out.plans[0][0, 2, :, 0] += 1.0  # 1 m off in x on every step
    out.plans[0][0, 0] += 100.0  # non-positive modes do not count
    out.predictions[0][0, 0, 1, :, 1] -= 0.5
    out.predictions[0][0, 0, 0] += 50.0
    out.predictions[0][0, 1] += 1000.0  # agent 2 is padding
    terms = int2planner_loss(out, b)
    assert float(terms["plan_reg"]) == pytest.approx(1.0)
    assert float(terms["pred_reg"]) == pytest.approx(0.5)


def test_classification_targets_the_positive_mode():
    b = _batch()
    out = _perfect_output(b)
    out.plan_logits[0][0, :3] = torch.tensor([0.0, 1.0, 2.0])
    terms = int2planner_loss(out, b)
    expected = -F.log_softmax(torch.tensor([0.0, 1.0, 2.0]), 0)[2]
    assert float(terms["plan_cls"]) == pytest.approx(float(expected), abs=1e-5)


def test_total_is_the_mean_over_iterations():
    b = _batch()
    out = _perfect_output(b, iterations=2)
    out.plans[0][0, 2, :, 0] += 1.0
    out.plans[1][0, 2, :, 0] += 3.0
    terms = int2planner_loss(out, b)
    assert float(terms["plan_reg"]) == pytest.approx(2.0)
    total = terms["plan_reg"] + terms["plan_cls"] + terms["pred_reg"] + terms["pred_cls"]
    assert float(terms["loss"]) == pytest.approx(float(total))


def test_without_predictions_only_the_plan_counts():
    b = _batch()
    out = replace(_perfect_output(b), predictions=None, prediction_logits=None)
    terms = int2planner_loss(out, b)
    assert float(terms["pred_reg"]) == 0.0 and float(terms["pred_cls"]) == 0.0


def test_loss_needs_ground_truth():
    b = replace(_batch(), future_xy=None, future_valid=None)
    with pytest.raises(ValueError, match="ground truth"):
        int2planner_loss(_perfect_output(_batch()), b)
