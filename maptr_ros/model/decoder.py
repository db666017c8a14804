"""Map decoder: hierarchical instance x point queries refined layer by layer on the BEV map."""

from __future__ import annotations

import torch
from torch import nn

from maptr_ros.model.attention import DeformableAttention, SelfAttention
from maptr_ros.model.bev_encoder import FFN
from maptr_ros.model.heads import ClassHead, PointHead


class DecoderLayer(nn.Module):
    """Self-attention over all queries, norm, deformable attention on BEV, norm, FFN, norm."""

    def __init__(
        self,
        embed_dims: int,
        ffn_dims: int,
        sa_heads: int,
        ca_heads: int,
        ca_points: int,
        dropout: float,
        attn_dropout: float,
    ) -> None:
        super().__init__()
        self.self_attn = SelfAttention(embed_dims, sa_heads, attn_dropout)
        self.norm1 = nn.LayerNorm(embed_dims)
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
    ) -> torch.Tensor:
        """``query (B, Q, C)``, ``bev (B, C, bev_h, bev_w)``, ``reference_points (B, Q, 2)``."""
        query = self.norm1(self.self_attn(query, query_pos))
        query = self.norm2(self.cross_attn(query, query_pos, bev, reference_points))
        return self.norm3(self.ffn(query))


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
    ) -> None:
        super().__init__()
        self.embed_dims = embed_dims
        self.num_queries = num_queries
        self.num_points = num_points
        self.instance_embedding = nn.Embedding(num_queries, 2 * embed_dims)
        self.point_embedding = nn.Embedding(num_points, 2 * embed_dims)
        self.reference_points = nn.Linear(embed_dims, 2)
        self.layers = nn.ModuleList(
            DecoderLayer(
                embed_dims, ffn_dims, sa_heads, ca_heads, ca_points, dropout, attn_dropout
            )
            for _ in range(num_layers)
        )
        self.cls_heads = nn.ModuleList(
            ClassHead(embed_dims, num_classes) for _ in range(num_layers)
        )
        self.pts_heads = nn.ModuleList(PointHead(embed_dims) for _ in range(num_layers))
        nn.init.xavier_uniform_(self.reference_points.weight)
        nn.init.zeros_(self.reference_points.bias)

    def forward(self, bev: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """BEV map ``(B, C, bev_h, bev_w)`` -> ``(cls_logits (L, B, N, K), pts (L, B, N, Nv, 2))``.

        Points are normalised BEV coordinates ``(x, y)`` in [0, 1].
        """
        b, c = bev.shape[:2]
        n, nv = self.num_queries, self.num_points
        queries = self.instance_embedding.weight[:, None, :] + self.point_embedding.weight[None]
        queries = queries.flatten(0, 1)[None].expand(b, -1, -1).to(bev.dtype)  # (B, N*Nv, 2C)
        query_pos, query = queries.split(self.embed_dims, dim=-1)
        reference = self.reference_points(query_pos).float().sigmoid()  # (B, N*Nv, 2)
        all_cls, all_pts = [], []
        for layer, cls_head, pts_head in zip(
            self.layers, self.cls_heads, self.pts_heads, strict=True
        ):
            query = layer(query, query_pos, bev, reference)
            pts = pts_head(query, reference)  # (B, N*Nv, 2)
            all_cls.append(cls_head(query.view(b, n, nv, c)).float())
            all_pts.append(pts.view(b, n, nv, 2))
            reference = pts.detach()
        return torch.stack(all_cls), torch.stack(all_pts)
