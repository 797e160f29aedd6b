"""The Int2Planner network: Context Encoder, Route Encoder, Trajectory Generator (paper, Fig. 1).

Input: a :class:`FeatureBatch` (ego frame at t0). Output: :class:`Int2PlannerOutput`, the plans,
predictions and their confidence logits of every one of the ``K`` iterations (the loss averages
over them; the last one is the model's answer).

Shapes: ``B`` batch, ``A`` agent rows (row ``EGO_ROW`` = 0 the ego), ``Pm``/``Pr`` map/route
polylines, ``Nq`` ego intention queries, ``M`` modes per other agent, ``Tf`` future steps,
``d`` width.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from int2planner.features.batch import FeatureBatch
from int2planner.features.builder import EGO_ROW
from int2planner.features.columns import AgentFeature, MapFeature, RouteFeature
from int2planner.model.basis import bspline_basis
from int2planner.model.config import Int2PlannerConfig
from int2planner.model.layers import (
    PointNetEncoder,
    QueryDecoderLayer,
    SelfAttentionBlock,
    _autocast_on,
    attention_mask,
    mlp,
    run_mlp,
)
from int2planner.planners.base import DT_S

MASKED_LOGIT = -1e9  # the confidence logit of a padded query
POSITION_SCALE = 0.02  # metres -> network units (1 / 50 m)
SPEED_SCALE = 0.1  # m/s -> network units
TRAJECTORY_UNIT_M = 10.0  # the heads regress positions in units of 10 m


def _scale(columns: type, pos: tuple[str, ...], speed: tuple[str, ...]) -> torch.Tensor:
    """(len(columns),) input multipliers: positions and speeds scaled, the rest kept."""
    s = torch.ones(len(columns))
    for name in pos:
        s[columns[name]] = POSITION_SCALE
    for name in speed:
        s[columns[name]] = SPEED_SCALE
    return s


AGENT_SCALE = _scale(AgentFeature, ("X", "Y"), ("VX", "VY"))
MAP_SCALE = _scale(MapFeature, ("X", "Y"), ("SPEED_LIMIT",))
ROUTE_SCALE = _scale(RouteFeature, ("X", "Y", "ARC_LENGTH"), ("SPEED_LIMIT",))


@dataclass(frozen=True)
class Int2PlannerOutput:
    """Outputs of the ``K`` iterations (or of the last one only), in the ego frame at t0 [m].

    - ``plans``: K x (B, Nq, Tf, 2) ego trajectories, one per ego intention query;
    - ``plan_logits``: K x (B, Nq) confidence logits (``MASKED_LOGIT`` on padded queries);
    - ``predictions``: K x (B, A - 1, M, Tf, 2) trajectories of agent rows 1.. (None without
      integrated prediction); ``prediction_logits``: K x (B, A - 1, M);
    - ``plan_velocities``: K x (B, Nq, Tf, 2) [m/s] the plans' analytic velocities (models with a
      ``trajectory_basis``; None for free points).
    """

    plans: list[torch.Tensor]
    plan_logits: list[torch.Tensor]
    predictions: list[torch.Tensor] | None
    prediction_logits: list[torch.Tensor] | None
    plan_velocities: list[torch.Tensor] | None = None

    @property
    def plan(self) -> torch.Tensor:
        """(B, Nq, Tf, 2) plans of the last iteration."""
        return self.plans[-1]

    @property
    def best_plan(self) -> torch.Tensor:
        """(B, Tf, 2) the most confident plan of the last iteration."""
        best = self.plan_logits[-1].argmax(-1)
        return self.plans[-1][torch.arange(len(best)), best]


class Int2PlannerModel(nn.Module):
    """Int2Planner. Which tensors are query / key / value is written at each attention call.

    Under bf16 autocast (``--precision bf16-mixed``) the linear layers run in bf16, while the
    attention kernels and the output heads (positions in metres) stay in float32.
    """

    def __init__(self, config: Int2PlannerConfig):
        super().__init__()
        self.config = config
        fc, mc = config.features, config.model
        d = mc.d_model
        self.num_future = fc.future_steps
        # Context Encoder: PointNets for agents and map, then self-attention over all tokens.
        self.agent_encoder = PointNetEncoder(len(AgentFeature), d, mc.point_layers, AGENT_SCALE)
        self.map_encoder = PointNetEncoder(len(MapFeature), d, mc.point_layers, MAP_SCALE)
        self.context_layers = nn.ModuleList(
            SelfAttentionBlock(d, mc.num_heads, mc.ffn_dim, mc.dropout) for _ in range(mc.context_layers)
        )
        self.context_norm = nn.LayerNorm(d)
        # Route Encoder: PointNet for route polylines, ego context token prepended, self-attention.
        if mc.route_embedding:
            self.route_encoder = PointNetEncoder(len(RouteFeature), d, mc.point_layers, ROUTE_SCALE)
            self.route_layers = nn.ModuleList(
                SelfAttentionBlock(d, mc.num_heads, mc.ffn_dim, mc.dropout) for _ in range(mc.route_layers)
            )
            self.route_norm = nn.LayerNorm(d)
        # Trajectory Generator: intention queries Q_g = MLP(G), query content from a learned
        # embedding (plus a projection of the agent's own context token), K decoder iterations.
        self.intention_mlp = mlp(2, d, d, 2)
        self.ego_query_embed = nn.Parameter(torch.randn(fc.num_ego_intentions, d) * 0.02)
        self.ego_token_proj = nn.Linear(d, d)
        self.pred_layers = nn.ModuleList(
            QueryDecoderLayer(d, mc.num_heads, mc.ffn_dim, mc.dropout) for _ in range(mc.iterations)
        )
        # (x, y) per step, or per B-spline control point, + a confidence logit
        self.num_coeffs = mc.trajectory_basis - 1 if mc.trajectory_basis else fc.future_steps
        out_dim = self.num_coeffs * 2 + 1
        if mc.trajectory_basis:
            pos, vel = bspline_basis(fc.future_steps, mc.trajectory_basis, DT_S)
            self.register_buffer("basis_pos", torch.as_tensor(pos, dtype=torch.float32), persistent=False)
            self.register_buffer("basis_vel", torch.as_tensor(vel, dtype=torch.float32), persistent=False)
        if mc.integrated_prediction:
            self.agent_query_embed = nn.Parameter(torch.randn(fc.num_agent_modes, d) * 0.02)
            self.agent_token_proj = nn.Linear(d, d)
            self.pred_heads = nn.ModuleList(
                nn.Sequential(nn.LayerNorm(d), mlp(d, d, out_dim, 2)) for _ in range(mc.iterations)
            )
        if mc.route_embedding:
            self.plan_layers = nn.ModuleList(
                QueryDecoderLayer(d, mc.num_heads, mc.ffn_dim, mc.dropout) for _ in range(mc.iterations)
            )
            self.route_content_norm = nn.ModuleList(nn.LayerNorm(d) for _ in range(mc.iterations))
        plan_in = 2 * d if mc.route_embedding else d
        self.ego_content_norm = nn.ModuleList(nn.LayerNorm(d) for _ in range(mc.iterations))
        self.plan_heads = nn.ModuleList(mlp(plan_in, d, out_dim, 2) for _ in range(mc.iterations))

    # -----------------------------------------------------------------------------------------

    def encode_context(self, batch: FeatureBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """C (B, A + Pm, d) and its mask (B, A + Pm); tokens 0..A-1 are the agent rows."""
        agents = self.agent_encoder(batch.agents, batch.agents_mask)  # (B, A, d)
        lanes = self.map_encoder(batch.map_polylines, batch.map_mask)  # (B, Pm, d)
        tokens = torch.cat([agents, lanes], dim=1)
        mask = torch.cat([batch.agents_valid, batch.map_valid], dim=1)
        mask4 = attention_mask(mask)  # (B, 1, 1, L): the attention's shape, made once
        for layer in self.context_layers:
            tokens = layer(tokens, mask4)  # query = key = value = the context tokens
        return self.context_norm(tokens), mask

    def encode_route(self, batch: FeatureBatch, ego_token: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """R (B, 1 + Pr, d) and its mask: [C_ego, PointNet(route polylines)] after self-attention."""
        route = self.route_encoder(batch.route_polylines, batch.route_mask)  # (B, Pr, d)
        tokens = torch.cat([ego_token[:, None], route], dim=1)
        ones = torch.ones_like(batch.route_valid[:, :1])
        mask = torch.cat([ones, batch.route_valid], dim=1)
        mask4 = attention_mask(mask)
        for layer in self.route_layers:
            tokens = layer(tokens, mask4)  # query = key = value = [ego token, route tokens]
        return self.route_norm(tokens), mask

    def forward(self, batch: FeatureBatch, all_iterations: bool | None = None) -> Int2PlannerOutput:
        """Outputs of every iteration (``all_iterations``, default in training: the loss needs
        them) or of the last one only (default in evaluation: the plan and route layers and the
        heads of earlier iterations feed nothing else and are skipped)."""
        mc = self.config.model
        if all_iterations is None:
            all_iterations = self.training
        B = batch.batch_size
        context, context_mask = self.encode_context(batch)
        ego_token = context[:, EGO_ROW]  # (B, d)
        if mc.route_embedding:
            route, route_mask = self.encode_route(batch, ego_token)
            route_mask4 = attention_mask(route_mask)

        # Ego queries: Nq intention points (route or cluster).
        nq = batch.ego_intention.shape[1]
        ego_pos = run_mlp(self.intention_mlp, batch.ego_intention * POSITION_SCALE)  # Q_g^EA (B, Nq, d)
        ego_q = self.ego_query_embed[:nq][None] + self.ego_token_proj(ego_token)[:, None]  # (B, Nq, d)
        ego_mask = batch.ego_intention_valid  # (B, Nq)
        context_mask4 = attention_mask(context_mask)  # (B, 1, 1, L), for every cross-attention
        ego_mask4 = attention_mask(ego_mask)

        # Other agents' queries: M cluster intention points each, rows 1..A-1. The ego's and the
        # agents' queries travel as one tensor (B, Nq + A'M, d): every per-query operation runs
        # once over all of them, only the self-attention runs per group (the ego's Nq queries,
        # each agent's M).
        predict = mc.integrated_prediction and batch.agents.shape[1] > 1
        M = 1
        if predict:
            agent_int = batch.agent_intention[:, EGO_ROW + 1 :]  # (B, A', M, 2)
            Ap, M = agent_int.shape[1], agent_int.shape[2]
            agent_pos = run_mlp(self.intention_mlp, agent_int * POSITION_SCALE)  # Q_g^SA (B, A', M, d)
            agent_tok = self.agent_token_proj(context[:, EGO_ROW + 1 : EGO_ROW + 1 + Ap])  # (B, A', d)
            agent_q = self.agent_query_embed[None, None] + agent_tok[:, :, None]  # (B, A', M, d)
            pose = batch.agent_pose[:, EGO_ROW + 1 :]  # (B, A', 3)
            cos, sin = torch.cos(pose[..., 2])[..., None, None], torch.sin(pose[..., 2])[..., None, None]
            pos = torch.cat([ego_pos, agent_pos.view(B, Ap * M, -1)], dim=1)  # (B, Nq + A'M, d)
            q_all = torch.cat([ego_q, agent_q.view(B, Ap * M, -1)], dim=1)
        else:
            pos, q_all = ego_pos, ego_q

        plans, plan_logits, preds, pred_logits, plan_vel = [], [], [], [], []
        fp32_heads = _autocast_on(q_all)
        for k in range(mc.iterations):
            layer = self.pred_layers[k]
            # Prediction layer, self-attention within the ego's queries and within each agent's:
            # query = key = content + Q_g, value = content.
            sa = layer.self_part_split(q_all, pos, nq, ego_mask4, M)  # (B, Nq + A'M, d)
            # Cross-attention into C: query = self-attention output + Q_g, key = value = C.
            q_all = layer.cross_part(sa, pos, context, context_mask4)
            if not (all_iterations or k == mc.iterations - 1):
                continue
            ego_q = q_all[:, :nq]  # Q_k^EA
            if predict:
                agent_q = q_all[:, nq:]  # Q_k^SA (B, A'M, d)
                out = self._head(self.pred_heads[k], agent_q, fp32_heads).view(B, Ap, M, -1)
                local = self._trajectory(out[..., :-1].reshape(B, Ap, M, self.num_coeffs, 2))  # own frame
                x = cos * local[..., 0] - sin * local[..., 1] + pose[..., 0, None, None]
                y = sin * local[..., 0] + cos * local[..., 1] + pose[..., 1, None, None]
                preds.append(torch.stack([x, y], dim=-1))  # (B, A', M, Tf, 2) ego frame
                pred_logits.append(out[..., -1])  # (B, A', M)
            # Planning layer: self-attention over the ego's queries only (query = key = Q_k^EA +
            # Q_g^EA, value = Q_k^EA), cross-attention into R (query = that output + Q_g^EA,
            # key = value = R) giving the route content R_k; head on [Q_k^EA, R_k].
            ego_feat = self.ego_content_norm[k](ego_q)
            if mc.route_embedding:
                r_k = self.plan_layers[k](ego_q, ego_pos, ego_mask4, route, route_mask4)  # (B, Nq, d)
                ego_feat = torch.cat([ego_feat, self.route_content_norm[k](r_k)], dim=-1)
            out = self._head(self.plan_heads[k], ego_feat, fp32_heads)  # (B, Nq, 2 Tf + 1)
            coeffs = out[..., :-1].reshape(B, nq, self.num_coeffs, 2)
            plans.append(self._trajectory(coeffs))
            if mc.trajectory_basis:
                plan_vel.append(torch.matmul(self.basis_vel, coeffs) * TRAJECTORY_UNIT_M)
            plan_logits.append(out[..., -1].masked_fill(~ego_mask, MASKED_LOGIT))
        return Int2PlannerOutput(
            plans=plans,
            plan_logits=plan_logits,
            predictions=preds if predict else None,
            prediction_logits=pred_logits if predict else None,
            plan_velocities=plan_vel if mc.trajectory_basis else None,
        )

    @staticmethod
    def _head(head: nn.Module, x: torch.Tensor, fp32: bool) -> torch.Tensor:
        """An output head; in float32 under autocast (its outputs are metres)."""
        if fp32:
            with torch.autocast(device_type=x.device.type, enabled=False):
                return run_mlp(head, x.float())
        return run_mlp(head, x)

    def _trajectory(self, coeffs: torch.Tensor) -> torch.Tensor:
        """(..., Tf, 2) positions [m] from head outputs (..., Nc, 2): B-spline coefficients or points."""
        if self.config.model.trajectory_basis:
            return torch.matmul(self.basis_pos, coeffs) * TRAJECTORY_UNIT_M  # (Tf, Nc) @ (..., Nc, 2)
        return coeffs * TRAJECTORY_UNIT_M


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
