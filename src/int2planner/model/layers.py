"""Building blocks: MLPs, the PointNet-like polyline encoder, attention on fused SDPA kernels.

Shapes: ``B`` batch, ``P`` polylines (or agents), ``N`` points per polyline, ``C`` input columns,
``L`` tokens, ``d`` model width. Masks are bool with True = valid (attend / keep).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812 (the universal spelling)
from torch import nn

NEG_FILL = -1e4  # stands for "no point" before the max-pool; replaced by 0 for empty polylines


def mlp(in_dim: int, hidden: int, out_dim: int, layers: int = 2) -> nn.Sequential:
    """``layers`` Linear layers, LayerNorm + ReLU between them (none after the last)."""
    mods: list[nn.Module] = []
    dim = in_dim
    for _ in range(layers - 1):
        mods += [nn.Linear(dim, hidden), nn.LayerNorm(hidden), nn.ReLU(inplace=True)]
        dim = hidden
    mods.append(nn.Linear(dim, out_dim))
    return nn.Sequential(*mods)


def run_mlp(seq: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``seq(x)`` for a Sequential of Linear / LayerNorm / ReLU / Dropout / nested Sequentials,
    with the functional calls made directly (a small model's forward is bound by per-call
    overhead: each module call costs a few microseconds of Python)."""
    for m in seq:
        if isinstance(m, nn.Linear):
            x = F.linear(x, m.weight, m.bias)
        elif isinstance(m, nn.LayerNorm):
            x = F.layer_norm(x, m.normalized_shape, m.weight, m.bias, m.eps)
        elif isinstance(m, nn.ReLU):
            x = F.relu_(x) if m.inplace else F.relu(x)
        elif isinstance(m, nn.Sequential):
            x = run_mlp(m, x)
        elif isinstance(m, nn.Dropout):
            if m.training and m.p > 0:
                x = m(x)
        else:
            x = m(x)
    return x


def _autocast_on(x: torch.Tensor) -> bool:
    return torch.is_autocast_enabled(x.device.type)


class PointNetEncoder(nn.Module):
    """Polylines -> tokens: a per-point MLP, then a max-pool over the valid points, then a linear.

    Only the valid points go through the MLP (gathered into one flat batch over all polylines of
    all samples), so padding costs nothing. ``input_scale`` (C,) multiplies the raw columns.
    """

    def __init__(self, in_dim: int, d: int, layers: int, input_scale: torch.Tensor):
        super().__init__()
        self.register_buffer("input_scale", input_scale.float().clone(), persistent=False)
        self.point_mlp = mlp(in_dim, d, d, layers)
        self.out = nn.Sequential(nn.ReLU(), nn.Linear(d, d))

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """x (B, P, N, C), mask (B, P, N) -> tokens (B, P, d); polylines without points give 0."""
        B, P, N, C = x.shape
        idx = mask.reshape(-1).nonzero().squeeze(1)  # (n_valid,)
        h = run_mlp(self.point_mlp, x.reshape(-1, C).index_select(0, idx) * self.input_scale)  # (n_valid, d)
        d = h.shape[-1]
        full = h.new_full((B * P * N, d), NEG_FILL).index_copy(0, idx, h)
        pooled = full.view(B, P, N, d).amax(dim=2)  # (B, P, d)
        valid = mask.any(-1, keepdim=True)  # (B, P, 1)
        out = F.linear(F.relu(torch.where(valid, pooled, 0.0)), self.out[1].weight, self.out[1].bias)
        return torch.where(valid, out, 0.0)


class Attention(nn.Module):
    """Multi-head attention on ``F.scaled_dot_product_attention``.

    ``query`` (B, Lq, d) attends ``key`` (B, Lk, d) and takes ``value`` (B, Lk, d); ``key_mask``
    (B, Lk) bool, True = may be attended. The q, k, v projections are one (3d, d) matrix, applied
    in one matmul to the inputs that are the same tensor (self-attention: query is key; encoders:
    all three; cross-attention: key is value).
    """

    def __init__(self, d: int, heads: int, dropout: float = 0.0):
        super().__init__()
        self.heads = heads
        self.d = d
        self.in_proj = nn.Linear(d, 3 * d)
        self.out_proj = nn.Linear(d, d)
        self.dropout = dropout

    def _project(
        self, query: torch.Tensor, key: torch.Tensor, value: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        d, w, b = self.d, self.in_proj.weight, self.in_proj.bias
        if query is key and key is value:
            return F.linear(query, w, b).split(d, dim=-1)
        if query is key:
            q, k = F.linear(query, w[: 2 * d], b[: 2 * d]).split(d, dim=-1)
            return q, k, F.linear(value, w[2 * d :], b[2 * d :])
        if key is value:
            k, v = F.linear(key, w[d:], b[d:]).split(d, dim=-1)
            return F.linear(query, w[:d], b[:d]), k, v
        return (
            F.linear(query, w[:d], b[:d]),
            F.linear(key, w[d : 2 * d], b[d : 2 * d]),
            F.linear(value, w[2 * d :], b[2 * d :]),
        )

    def forward(
        self, query: torch.Tensor, key: torch.Tensor, value: torch.Tensor, key_mask: torch.Tensor | None
    ) -> torch.Tensor:
        q, k, v = self._project(query, key, value)
        return F.linear(self.attend(q, k, v, key_mask), self.out_proj.weight, self.out_proj.bias)

    def attend(
        self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, key_mask: torch.Tensor | None
    ) -> torch.Tensor:
        """Projected q (B, Lq, d), k, v (B, Lk, d) -> the heads' outputs (B, Lq, d), before
        ``out_proj``. ``key_mask`` (B, Lk) bool, or already (B, 1, 1, Lk)."""
        B, Lq, d = q.shape
        Lk = k.shape[1]
        h = self.heads
        q = q.view(B, Lq, h, d // h).transpose(1, 2)  # (B, h, Lq, dh)
        k = k.view(B, Lk, h, d // h).transpose(1, 2)  # (B, h, Lk, dh)
        v = v.view(B, Lk, h, d // h).transpose(1, 2)
        mask = key_mask if key_mask is None or key_mask.dim() == 4 else attention_mask(key_mask)
        drop = self.dropout if self.training else 0.0
        if torch.onnx.is_in_onnx_export() and not drop:
            out = _explicit_attention(q, k, v, mask)
        elif _autocast_on(q):
            # The attention itself runs in float32 even under bf16 autocast: the fused CPU kernel
            # is faster in float32, and the softmax keeps its precision; the projections use bf16.
            with torch.autocast(device_type=q.device.type, enabled=False):
                out = F.scaled_dot_product_attention(
                    q.float(), k.float(), v.float(), attn_mask=mask, dropout_p=drop
                )
        else:
            out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=drop)  # (B, h, Lq, dh)
        return out.transpose(1, 2).reshape(B, Lq, d)


MASK_BIAS = -1e9  # added to the scores of keys that may not be attended (exp() of it is 0)


def attention_mask(mask: torch.Tensor) -> torch.Tensor:
    """A key mask (B, L) bool in the shape attention takes, (B, 1, 1, L): made once per forward
    for all the layers that attend the same keys. In the ONNX export it is the additive bias
    (0 / ``MASK_BIAS``), so that the graph converts it once, not in every layer."""
    mask = mask[:, None, None]
    if torch.onnx.is_in_onnx_export():
        return torch.where(mask, 0.0, MASK_BIAS)
    return mask


def _explicit_attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None
) -> torch.Tensor:
    """softmax(q k^T / sqrt(dh) + bias) v, q (B, h, Lq, dh), k, v (B, h, Lk, dh), mask bool or
    an additive bias (B, 1, 1, Lk): the ONNX export's attention. The exporter's own lowering of
    ``scaled_dot_product_attention`` takes about 16 graph nodes (shape arithmetic for k^T, both
    inputs scaled, a NaN guard after the softmax), this one 6 (onnxruntime fuses the transpose
    and the scale into its matmul); onnxruntime's time at these sizes goes mostly per node.
    Same values as the fused kernel wherever a query may attend at least one key (always the
    case here: the ego's context token, the ego's route token and at least one intention point
    are always valid)."""
    scores = torch.matmul(q * (q.shape[-1] ** -0.5), k.transpose(-1, -2))
    if mask is not None:
        scores = scores + (torch.where(mask, 0.0, MASK_BIAS) if mask.dtype == torch.bool else mask)
    return torch.matmul(torch.softmax(scores, dim=-1), v)


class FeedForward(nn.Module):
    def __init__(self, d: int, ffn_dim: int, dropout: float = 0.0):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(d, ffn_dim), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(ffn_dim, d)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return run_mlp(self.net, x)


def _ln(norm: nn.LayerNorm, x: torch.Tensor) -> torch.Tensor:
    return F.layer_norm(x, norm.normalized_shape, norm.weight, norm.bias, norm.eps)


class SelfAttentionBlock(nn.Module):
    """Pre-norm transformer encoder layer: query = key = value = the tokens."""

    def __init__(self, d: int, heads: int, ffn_dim: int, dropout: float = 0.0):
        super().__init__()
        self.norm1 = nn.LayerNorm(d)
        self.attn = Attention(d, heads, dropout)
        self.norm2 = nn.LayerNorm(d)
        self.ffn = FeedForward(d, ffn_dim, dropout)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """x (B, L, d), mask (B, L) or (B, 1, 1, L) -> (B, L, d)."""
        y = _ln(self.norm1, x)
        x = x + self.attn(y, y, y, mask)
        return x + self.ffn(_ln(self.norm2, x))


class QueryDecoderLayer(nn.Module):
    """One trajectory-decoder layer (the paper's Fig. 1d), pre-norm.

    1. self-attention among the queries of one agent: query = key = content + Q_g (the intention
       query as position embedding), value = content;
    2. cross-attention: query = the self-attention output + Q_g, key = value = the memory
       (the context embedding C for prediction, the route embedding R for planning);
    3. feed-forward.

    The two halves are exposed separately so that queries of different mode counts (the ego's
    N_q and the agents' M) share one cross-attention call.
    """

    def __init__(self, d: int, heads: int, ffn_dim: int, dropout: float = 0.0):
        super().__init__()
        self.norm_sa = nn.LayerNorm(d)
        self.self_attn = Attention(d, heads, dropout)
        self.norm_ca = nn.LayerNorm(d)
        self.cross_attn = Attention(d, heads, dropout)
        self.norm_ffn = nn.LayerNorm(d)
        self.ffn = FeedForward(d, ffn_dim, dropout)

    def self_part(self, content: torch.Tensor, pos: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """content, pos (G, Q, d) (G groups of Q queries), mask (G, Q) -> (G, Q, d)."""
        y = _ln(self.norm_sa, content)
        qk = y + pos
        return content + self.self_attn(qk, qk, y, mask)

    def self_part_split(
        self,
        content: torch.Tensor,
        pos: torch.Tensor,
        first: int,
        first_mask: torch.Tensor | None,
        group: int,
    ) -> torch.Tensor:
        """:meth:`self_part` of two kinds of query groups in one tensor: content, pos
        (B, first + G * group, d), where the ``first`` queries of each sample form one group
        (key mask ``first_mask`` (B, first) or :func:`attention_mask`'s) and the rest ``G``
        groups of ``group`` queries each (unmasked). The per-token work (norm, projections,
        output projection) runs once over all queries; only the attention itself runs per kind.
        Same result as :meth:`self_part` on the parts."""
        B, L, d = content.shape
        y = _ln(self.norm_sa, content)
        qk = y + pos
        a = self.self_attn
        w, b = a.in_proj.weight, a.in_proj.bias
        q, k = F.linear(qk, w[: 2 * d], b[: 2 * d]).split(d, dim=-1)
        v = F.linear(y, w[2 * d :], b[2 * d :])
        out = a.attend(q[:, :first], k[:, :first], v[:, :first], first_mask)  # (B, first, d)
        if first < L:
            rest = (L - first) // group

            def grouped(t: torch.Tensor) -> torch.Tensor:
                return t[:, first:].reshape(B * rest, group, d)

            others = a.attend(grouped(q), grouped(k), grouped(v), None).view(B, L - first, d)
            out = torch.cat([out, others], dim=1)
        return content + F.linear(out, a.out_proj.weight, a.out_proj.bias)

    def cross_part(
        self, x: torch.Tensor, pos: torch.Tensor, memory: torch.Tensor, memory_mask: torch.Tensor
    ) -> torch.Tensor:
        """x, pos (B, Q, d), memory (B, L, d), memory_mask (B, L) or (B, 1, 1, L) -> (B, Q, d)."""
        x = x + self.cross_attn(_ln(self.norm_ca, x) + pos, memory, memory, memory_mask)
        return x + self.ffn(_ln(self.norm_ffn, x))

    def forward(
        self,
        content: torch.Tensor,
        pos: torch.Tensor,
        mask: torch.Tensor | None,
        memory: torch.Tensor,
        memory_mask: torch.Tensor,
    ) -> torch.Tensor:
        return self.cross_part(self.self_part(content, pos, mask), pos, memory, memory_mask)
