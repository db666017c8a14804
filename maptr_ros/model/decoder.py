"""Map decoder: hierarchical instance x point queries refined layer by layer on the BEV map.

Two kinds of query self-attention (``self_attn``):

``full`` (MapTR):
    one attention over all ``N x Nv`` point queries.
``decoupled`` (MapTRv2):
    attention across instances (point ``j`` of every instance with point ``j`` of the
    others), then within each instance (its ``Nv`` points): ``Nv N^2 + N Nv^2`` attention
    logits instead of ``(N Nv)^2``, about 19x fewer for 100 x 20 queries.

One-to-many queries (MapTRv2's hybrid matching, ``num_one2many > 0``): extra instance
queries that run through the same layers and heads in training only, kept apart from the
``N`` one-to-one queries by the self-attention mask (neither group sees the other). Unless
asked for (``with_one2many``) they are not built at all, so inference is unchanged and costs
nothing extra.
"""

from __future__ import annotations

import torch
from torch import nn

from maptr_ros.model.attention import DeformableAttention, SelfAttention
from maptr_ros.model.bev_encoder import FFN
from maptr_ros.model.heads import ClassHead, PointHead

SELF_ATTN_KINDS: tuple[str, ...] = ("full", "decoupled")


class DecoderLayer(nn.Module):
    """Query self-attention (full or decoupled), norm, deformable attention on BEV, norm, FFN,
    norm (post-norm, each block with its residual)."""

    def __init__(
        self,
        embed_dims: int,
        ffn_dims: int,
        sa_heads: int,
        ca_heads: int,
        ca_points: int,
        dropout: float,
        attn_dropout: float,
        self_attn: str = "full",
    ) -> None:
        super().__init__()
        if self_attn not in SELF_ATTN_KINDS:
            msg = f"self_attn must be one of {SELF_ATTN_KINDS}, got {self_attn!r}"
            raise ValueError(msg)
        self.decoupled = self_attn == "decoupled"
        # In the decoupled layer ``self_attn`` is the attention across instances.
        self.self_attn = SelfAttention(embed_dims, sa_heads, attn_dropout)
        self.norm1 = nn.LayerNorm(embed_dims)
        if self.decoupled:
            self.intra_attn = SelfAttention(embed_dims, sa_heads, attn_dropout)
            self.intra_norm = nn.LayerNorm(embed_dims)
        self.cross_attn = DeformableAttention(embed_dims, ca_heads, ca_points, dropout)
        self.norm2 = nn.LayerNorm(embed_dims)
        self.ffn = FFN(embed_dims, ffn_dims, dropout)
        self.norm3 = nn.LayerNorm(embed_dims)

    def forward(
        self,
        query: torch.Tensor,
        query_pos: torch.Tensor,
        bev: torch.Tensor,
        reference_points: torch.Tensor,
        num_points: int,
        instance_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """One layer.

        Args:
            query, query_pos: ``(B, N * Nv, C)``, instance-major (``q = i * Nv + j``).
            bev: ``(B, C, bev_h, bev_w)``.
            reference_points: ``(B, N * Nv, 2)`` normalised.
            num_points: ``Nv``.
            instance_mask: ``(N, N)`` bool, True where instance ``i`` may attend to ``k``
                (None: all).
        """
        if self.decoupled:
            query = self.norm1(self._across_instances(query, query_pos, num_points, instance_mask))
            query = self.intra_norm(self._within_instances(query, query_pos, num_points))
        else:
            mask = None
            if instance_mask is not None:
                mask = instance_mask.repeat_interleave(num_points, 0)
                mask = mask.repeat_interleave(num_points, 1)
            query = self.norm1(self.self_attn(query, query_pos, mask))
        query = self.norm2(self.cross_attn(query, query_pos, bev, reference_points))
        return self.norm3(self.ffn(query))

    def _across_instances(
        self,
        query: torch.Tensor,
        query_pos: torch.Tensor,
        num_points: int,
        instance_mask: torch.Tensor | None,
    ) -> torch.Tensor:
        b, q, c = query.shape
        n = q // num_points

        def by_point(x: torch.Tensor) -> torch.Tensor:  # (B, N*Nv, C) -> (B*Nv, N, C)
            x = x.expand(b, -1, -1) if x.shape[0] != b else x
            return x.view(b, n, num_points, c).transpose(1, 2).reshape(b * num_points, n, c)

        out = self.self_attn(by_point(query), by_point(query_pos), instance_mask)
        return out.view(b, num_points, n, c).transpose(1, 2).reshape(b, q, c)

    def _within_instances(
        self, query: torch.Tensor, query_pos: torch.Tensor, num_points: int
    ) -> torch.Tensor:
        b, q, c = query.shape
        pos = query_pos.expand(b, -1, -1) if query_pos.shape[0] != b else query_pos
        out = self.intra_attn(
            query.reshape(b * (q // num_points), num_points, c),
            pos.reshape(b * (q // num_points), num_points, c),
        )
        return out.view(b, q, c)


class MapDecoder(nn.Module):
    """Hierarchical queries, decoder layers with per-layer heads and iterative refinement.

    Query ``(i, j)`` (instance ``i``, point ``j``) is ``instance_embedding[i] +
    point_embedding[j]`` (``2 * C`` wide), split into a positional and a content half. Each
    layer's predicted points, detached, are the next layer's reference points.

    Args:
        embed_dims, ffn_dims: channels.
        num_queries: instances N.
        num_points: points per instance Nv.
        num_layers: decoder layers.
        num_classes: classes.
        sa_heads: self-attention heads.
        ca_heads, ca_points: cross-attention heads and points.
        dropout: dropout of the attention outputs and feed-forward blocks.
        attn_dropout: dropout of the self-attention probabilities.
        self_attn: ``full`` or ``decoupled`` (module docstring).
        num_one2many: extra instance queries for one-to-many matching, in training only.
    """

    def __init__(
        self,
        embed_dims: int,
        ffn_dims: int,
        num_queries: int,
        num_points: int,
        num_layers: int,
        num_classes: int,
        sa_heads: int = 4,
        ca_heads: int = 8,
        ca_points: int = 4,
        dropout: float = 0.1,
        attn_dropout: float = 0.1,
        self_attn: str = "full",
        num_one2many: int = 0,
    ) -> None:
        super().__init__()
        self.embed_dims = embed_dims
        self.num_queries = num_queries
        self.num_one2many = num_one2many
        self.num_points = num_points
        self.instance_embedding = nn.Embedding(num_queries + num_one2many, 2 * embed_dims)
        self.point_embedding = nn.Embedding(num_points, 2 * embed_dims)
        self.reference_points = nn.Linear(embed_dims, 2)
        self.layers = nn.ModuleList(
            DecoderLayer(
                embed_dims,
                ffn_dims,
                sa_heads,
                ca_heads,
                ca_points,
                dropout,
                attn_dropout,
                self_attn,
            )
            for _ in range(num_layers)
        )
        self.cls_heads = nn.ModuleList(
            ClassHead(embed_dims, num_classes) for _ in range(num_layers)
        )
        self.pts_heads = nn.ModuleList(PointHead(embed_dims) for _ in range(num_layers))
        nn.init.xavier_uniform_(self.reference_points.weight)
        nn.init.zeros_(self.reference_points.bias)

    def group_mask(self, device: torch.device) -> torch.Tensor:
        """``(N + M, N + M)`` bool: True where instance i may attend to instance k (within
        the one-to-one group and within the one-to-many group)."""
        group = torch.arange(self.num_queries + self.num_one2many, device=device)
        group = group >= self.num_queries
        return group[:, None] == group[None, :]

    def forward(
        self, bev: torch.Tensor, with_one2many: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """BEV map ``(B, C, bev_h, bev_w)`` -> ``(cls_logits (L, B, N', K), pts (L, B, N', Nv,
        2))``, points normalised BEV ``(x, y)`` in [0, 1].

        ``N' = N``, or with ``with_one2many`` (training) ``N + M``: the one-to-many queries
        after the one-to-one ones.
        """
        with_one2many = with_one2many and self.num_one2many > 0
        b, c = bev.shape[:2]
        n = self.num_queries + (self.num_one2many if with_one2many else 0)
        nv = self.num_points
        instances = self.instance_embedding.weight[:n]
        queries = instances[:, None, :] + self.point_embedding.weight[None]
        queries = queries.flatten(0, 1)[None].expand(b, -1, -1).to(bev.dtype)  # (B, N*Nv, 2C)
        query_pos, query = queries.split(self.embed_dims, dim=-1)
        reference = self.reference_points(query_pos).float().sigmoid()  # (B, N*Nv, 2)
        mask = self.group_mask(bev.device) if with_one2many else None
        all_cls, all_pts = [], []
        for layer, cls_head, pts_head in zip(
            self.layers, self.cls_heads, self.pts_heads, strict=True
        ):
            query = layer(query, query_pos, bev, reference, nv, mask)
            pts = pts_head(query, reference)  # (B, N*Nv, 2)
            all_cls.append(cls_head(query.view(b, n, nv, c)).float())
            all_pts.append(pts.view(b, n, nv, 2))
            reference = pts.detach()
        return torch.stack(all_cls), torch.stack(all_pts)
