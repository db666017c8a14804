"""Attention blocks shared by the BEV encoder and the map decoder.

``DeformableAttention`` is single-level deformable attention (Deformable DETR) written with
``grid_sample``: every query samples a few learned offsets around its reference point on a
feature map, bilinearly, and sums them with learned weights. ``TemporalSelfAttention`` is
BEVFormer's variant on the BEV map, as the reference runs it without a previous BEV.
``SelfAttention`` is plain multi-head attention through ``scaled_dot_product_attention``, or
in bf16 on CPUs with AVX-512-BF16 the fused kernel of ``maptr_ros.model.kernels``.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional

from maptr_ros.model.kernels import attention_kernel, kernels_for


def inverse_sigmoid(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """Logit of ``x`` clamped to ``[eps, 1 - eps]``."""
    x = x.clamp(0.0, 1.0)
    return torch.log(x.clamp(min=eps) / (1.0 - x).clamp(min=eps))


def _init_sampling(module: nn.Module, heads: int, slots: int, points: int) -> None:
    """Deformable-attention start: offsets on a ring, one direction per head, point i at
    radius i + 1 cells (the same in every slot); uniform weights; xavier projections."""
    nn.init.zeros_(module.sampling_offsets.weight)
    theta = torch.arange(heads, dtype=torch.float32) * (2.0 * math.pi / heads)
    ring = torch.stack([theta.cos(), theta.sin()], -1)
    ring = ring / ring.abs().max(-1, keepdim=True).values
    radius = torch.arange(1, points + 1, dtype=torch.float32)
    offsets = ring[:, None, None, :] * radius[None, None, :, None]  # (heads, 1, points, 2)
    with torch.no_grad():
        module.sampling_offsets.bias.copy_(offsets.expand(-1, slots, -1, -1).flatten())
    nn.init.zeros_(module.attention_weights.weight)
    nn.init.zeros_(module.attention_weights.bias)
    for lin in (module.value_proj, module.output_proj):
        nn.init.xavier_uniform_(lin.weight)
        nn.init.zeros_(lin.bias)


class DeformableAttention(nn.Module):
    """Deformable attention on one feature map, with residual and dropout.

    Args:
        embed_dims: channels of queries and values.
        num_heads: attention heads.
        num_points: sampled points per head.
        dropout: dropout on the output before the residual.
    """

    def __init__(
        self, embed_dims: int, num_heads: int = 8, num_points: int = 4, dropout: float = 0.1
    ) -> None:
        super().__init__()
        if embed_dims % num_heads:
            msg = f"embed_dims {embed_dims} is not divisible by num_heads {num_heads}"
            raise ValueError(msg)
        self.embed_dims = embed_dims
        self.num_heads = num_heads
        self.num_points = num_points
        self.sampling_offsets = nn.Linear(embed_dims, num_heads * num_points * 2)
        self.attention_weights = nn.Linear(embed_dims, num_heads * num_points)
        self.value_proj = nn.Linear(embed_dims, embed_dims)
        self.output_proj = nn.Linear(embed_dims, embed_dims)
        self.dropout = nn.Dropout(dropout)
        _init_sampling(self, num_heads, 1, num_points)

    def forward(
        self,
        query: torch.Tensor,
        query_pos: torch.Tensor | None,
        value: torch.Tensor,
        reference_points: torch.Tensor,
    ) -> torch.Tensor:
        """Attend from queries to a feature map.

        Args:
            query: ``(B, Q, C)``; also the residual.
            query_pos: ``(B or 1, Q, C)`` positional encoding added to the query, or None.
            value: feature map ``(B, C, H, W)``.
            reference_points: ``(B, Q, 2)`` normalised ``(x, y)`` in [0, 1] of the map
                (x along W, y along H).

        Returns:
            ``(B, Q, C)``: query + attention output.
        """
        b, q, _ = query.shape
        h, w = value.shape[-2:]
        heads, points = self.num_heads, self.num_points
        q_in = query if query_pos is None else query + query_pos
        v = self.value_proj(value.flatten(2).transpose(1, 2))  # (B, H*W, C)
        offsets = self.sampling_offsets(q_in).view(b, q, heads, points, 2)
        logits = self.attention_weights(q_in).view(b, q, heads, points)
        out = deform_attend(v, (h, w), reference_points, offsets, logits, points).to(query.dtype)
        return query + self.dropout(self.output_proj(out))


def deform_attend(
    value: torch.Tensor,
    shape: tuple[int, int],
    reference: torch.Tensor,
    offsets: torch.Tensor,
    logits: torch.Tensor,
    group: int,
    scale: float = 1.0,
) -> torch.Tensor:
    """Deformable attention's sampling from the raw outputs of its projections: the fused
    CPU kernel where it can run (softmax, locations, samples and sum in one pass), else the
    same steps in PyTorch through ``sample``.

    Args:
        value: ``(B, H * W, C)`` row-major map, channels innermost, head-major channels.
        shape: the map's ``(H, W)``.
        reference: ``(B, Q, 2)`` normalised ``(x, y)`` in [0, 1] of the map.
        offsets: ``(B, Q, heads, points, 2)`` from the reference point, in map cells.
        logits: ``(B, Q, heads, points)`` attention logits; the weights are their softmax over
            each run of ``group`` points, times ``scale``.
        group: points per softmax.
        scale: factor of the weights.

    Returns:
        ``(B, Q, C)`` in ``value``'s dtype.
    """
    ext = kernels_for(value, offsets, logits)
    if ext is not None and value.dtype in (torch.float32, torch.bfloat16):
        h, w = shape
        return ext.deform_attend(value, h, w, reference, offsets, logits, group, scale)
    b, q, heads, points = logits.shape
    weights = logits.float().view(b, q, heads, points // group, group).softmax(-1) * scale
    location = reference.float()[:, :, None, None, :] + offsets.float() / offsets.new_tensor(
        [shape[1], shape[0]], dtype=torch.float32
    )
    grid = 2.0 * location - 1.0  # grid_sample's [-1, 1] over the map
    return sample(value, shape, grid, weights.view(b, q, heads, points)).to(value.dtype)


def sample(
    value: torch.Tensor, shape: tuple[int, int], grid: torch.Tensor, weights: torch.Tensor
) -> torch.Tensor:
    """Weighted bilinear samples of a multi-head map, summed over each head's points: the
    fused CPU kernel where it can run (``maptr_ros.model.kernels``), else ``grid_sample``.

    Args:
        value: ``(B, H * W, C)`` row-major map, channels innermost, head-major channels.
        shape: the map's ``(H, W)``.
        grid: ``(B, Q, heads, points, 2)`` float32 in grid_sample's [-1, 1] coordinates
            (``align_corners=False``, zero padding).
        weights: ``(B, Q, heads, points)`` float32.

    Returns:
        ``(B, Q, C)`` float32.
    """
    ext = kernels_for(value, grid, weights)
    if ext is not None and value.dtype in (torch.float32, torch.bfloat16):
        return ext.deform_sample(value, shape[0], shape[1], grid, weights)
    b, _, c = value.shape
    heads = grid.shape[2]
    value = value.transpose(1, 2).reshape(b * heads, c // heads, *shape)
    return _sample(value, grid, weights, heads)


def _sample(
    value: torch.Tensor, grid: torch.Tensor, weights: torch.Tensor, heads: int
) -> torch.Tensor:
    """Weighted bilinear samples of a per-head map with ``grid_sample``: the PyTorch path of
    ``sample`` and the oracle of its kernel.

    Args:
        value: ``(B * heads, C / heads, H, W)``.
        grid: ``(B, Q, heads, points, 2)`` in grid_sample's [-1, 1] coordinates.
        weights: ``(B, Q, heads, points)``.
        heads: number of heads.

    Returns:
        ``(B, Q, C)``, channels head-major.
    """
    b, q, _, points, _ = grid.shape
    # Points before queries: the sum over points then adds whole (C/heads, Q) planes, which
    # vectorises (a sum over an innermost dimension of 4 does not): about 2x faster on CPU,
    # the same numbers.
    grid = grid.permute(0, 2, 3, 1, 4).reshape(b * heads, points, q, 2)
    # grid_sample is faster in float32 than in bfloat16 on CPU: sample in float32.
    sampled = functional.grid_sample(
        value.float(), grid, mode="bilinear", padding_mode="zeros", align_corners=False
    )  # (B*heads, C/heads, points, Q)
    # Contiguous weights: with B = 1 the reshape is a view whose Q stride is heads * points,
    # and a product over that stride does not vectorise (4-6x slower on CPU). One fused
    # multiply-add per point keeps the (C/heads, Q) sum in cache instead of writing and
    # re-reading the whole (C/heads, points, Q) product.
    weights = weights.permute(0, 2, 3, 1).reshape(b * heads, 1, points, q).contiguous()
    out = sampled[:, :, 0] * weights[:, :, 0]  # (B*heads, C/heads, Q)
    for point in range(1, points):
        out.addcmul_(sampled[:, :, point], weights[:, :, point])
    return out.view(b, heads * value.shape[1], q).transpose(1, 2)  # also for Q = 0


class TemporalSelfAttention(nn.Module):
    """BEVFormer's temporal self-attention on the BEV map, without a previous BEV.

    The reference keeps two queue slots (previous and current BEV); with no previous BEV both
    slots hold the current BEV queries, so both sample the same value map, each with its own
    offsets and weights, and the slots are averaged. Offsets and weights are computed from
    ``cat([query, query + query_pos])``, the values from the query alone.

    Args:
        embed_dims: channels of the BEV queries.
        num_heads: attention heads.
        num_points: sampled points per head and slot.
        num_slots: queue slots (the reference: 2).
        dropout: dropout on the output before the residual.
    """

    def __init__(
        self,
        embed_dims: int,
        num_heads: int = 8,
        num_points: int = 4,
        num_slots: int = 2,
        dropout: float = 0.1,
    ) -> None:
        super().__init__()
        if embed_dims % num_heads:
            msg = f"embed_dims {embed_dims} is not divisible by num_heads {num_heads}"
            raise ValueError(msg)
        self.num_heads, self.num_points, self.num_slots = num_heads, num_points, num_slots
        sampled = num_heads * num_slots * num_points
        self.sampling_offsets = nn.Linear(num_slots * embed_dims, sampled * 2)
        self.attention_weights = nn.Linear(num_slots * embed_dims, sampled)
        self.value_proj = nn.Linear(embed_dims, embed_dims)
        self.output_proj = nn.Linear(embed_dims, embed_dims)
        self.dropout = nn.Dropout(dropout)
        _init_sampling(self, num_heads, num_slots, num_points)

    def forward(
        self,
        query: torch.Tensor,
        query_pos: torch.Tensor,
        shape: tuple[int, int],
        reference_points: torch.Tensor,
    ) -> torch.Tensor:
        """Attend from BEV queries to themselves.

        Args:
            query: BEV queries ``(B, H * W, C)``, row-major; also the residual.
            query_pos: ``(B or 1, H * W, C)``.
            shape: BEV grid ``(H, W)``.
            reference_points: ``(B, H * W, 2)`` normalised ``(x, y)`` cell centres.

        Returns:
            ``(B, H * W, C)``.
        """
        b, q, _ = query.shape
        h, w = shape
        heads, slots, points = self.num_heads, self.num_slots, self.num_points
        both = torch.cat([query, query + query_pos], -1)
        offsets = self.sampling_offsets(both).view(b, q, heads, slots * points, 2)
        logits = self.attention_weights(both).view(b, q, heads, slots * points)
        value = self.value_proj(query)  # (B, H * W, C)
        # Softmax per slot; the mean over slots folds into the weights.
        out = deform_attend(value, (h, w), reference_points, offsets, logits, points, 1.0 / slots)
        return query + self.dropout(self.output_proj(out.to(query.dtype)))


class SelfAttention(nn.Module):
    """Multi-head self-attention (post-residual, no norm) with attention dropout.

    Args:
        embed_dims: channels.
        num_heads: heads.
        dropout: dropout on the attention probabilities while training.
    """

    def __init__(self, embed_dims: int, num_heads: int = 4, dropout: float = 0.1) -> None:
        super().__init__()
        if embed_dims % num_heads:
            msg = f"embed_dims {embed_dims} is not divisible by num_heads {num_heads}"
            raise ValueError(msg)
        self.num_heads = num_heads
        self.dropout = dropout
        self.q_proj = nn.Linear(embed_dims, embed_dims)
        self.k_proj = nn.Linear(embed_dims, embed_dims)
        self.v_proj = nn.Linear(embed_dims, embed_dims)
        self.out_proj = nn.Linear(embed_dims, embed_dims)
        for lin in (self.q_proj, self.k_proj, self.v_proj, self.out_proj):
            nn.init.xavier_uniform_(lin.weight)
            nn.init.zeros_(lin.bias)

    def forward(
        self,
        query: torch.Tensor,
        query_pos: torch.Tensor | None,
        attn_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``query (B, Q, C)``, ``query_pos (B or 1, Q, C)`` -> ``(B, Q, C)`` with residual.

        Queries and keys carry the positional encoding, values do not. ``attn_mask (Q, Q)``
        bool, True where query i may attend to key j (None: all).
        """
        qk = query if query_pos is None else query + query_pos
        dropout = self.dropout if self.training else 0.0
        q, k, v = self.q_proj(qk), self.k_proj(qk), self.v_proj(query)
        out = multi_head_attention(q, k, v, self.num_heads, attn_mask, dropout)
        return query + self.out_proj(out)


def multi_head_attention(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    heads: int,
    attn_mask: torch.Tensor | None = None,
    dropout_p: float = 0.0,
) -> torch.Tensor:
    """Scaled dot-product attention per head of ``q (B, L, C)`` over ``k, v (B, S, C)``
    (head ``h`` on channels ``[h * C / heads, (h + 1) * C / heads)``) -> ``(B, L, C)``.

    The fused bf16 kernel where it can run (bf16 CPU tensors, no mask, no dropout, no
    autograd, a CPU with AVX-512-BF16: ``maptr_ros.model.kernels.attention_kernel``), else
    ``scaled_dot_product_attention``, its oracle.
    """
    b, length, c = q.shape
    if attn_mask is None and dropout_p == 0.0:
        ext = attention_kernel(q, k, v, heads)
        if ext is not None:
            return ext.attention_bf16(q, k, v, heads, (c // heads) ** -0.5)

    def split(x: torch.Tensor) -> torch.Tensor:  # (B, L, C) -> (B, heads, L, C / heads)
        return x.view(b, x.shape[1], heads, c // heads).transpose(1, 2)

    out = functional.scaled_dot_product_attention(
        split(q), split(k), split(v), attn_mask=attn_mask, dropout_p=dropout_p
    )  # (B, heads, L, C/heads)
    return out.transpose(1, 2).reshape(b, length, c)
