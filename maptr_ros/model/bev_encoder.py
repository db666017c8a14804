"""The BEV encoder: learned BEV queries (plus the ego-motion embedding) refined by encoder
layers of BEV self-attention and GKT cross-attention to the camera features.

One layer is post-norm: self-attention, norm, GKT cross-attention (``maptr_ros.model.gkt``),
norm, feed-forward, norm. The BEV positional encoding enters the self-attention only (and
the ``masked`` GKT's weights). ``config.bev_self_attn`` picks the self-attention: the
reference's ``TemporalSelfAttention`` or a single ``DeformableAttention``.
"""

from __future__ import annotations

import torch
from torch import nn

from maptr_ros.can_bus import CAN_BUS_SIZE
from maptr_ros.model.attention import DeformableAttention, TemporalSelfAttention
from maptr_ros.model.gkt import GKTCrossAttention, bev_cell_centres


class LearnedPositionalEncoding(nn.Module):
    """Learned row/column encoding of a BEV grid: ``cat(col_embed[x], row_embed[y])``."""

    def __init__(self, bev_h: int, bev_w: int, embed_dims: int) -> None:
        super().__init__()
        self.row_embed = nn.Embedding(bev_h, embed_dims // 2)
        self.col_embed = nn.Embedding(bev_w, embed_dims // 2)
        nn.init.uniform_(self.row_embed.weight)
        nn.init.uniform_(self.col_embed.weight)

    def forward(self) -> torch.Tensor:
        """Encoding ``(bev_h * bev_w, embed_dims)``, row-major."""
        h, w = self.row_embed.num_embeddings, self.col_embed.num_embeddings
        row = self.row_embed.weight[:, None, :].expand(h, w, -1)
        col = self.col_embed.weight[None, :, :].expand(h, w, -1)
        return torch.cat([col, row], -1).flatten(0, 1)


class FFN(nn.Module):
    """Feed-forward block ``C -> hidden -> C`` with ReLU, dropout and residual."""

    def __init__(self, embed_dims: int, hidden_dims: int, dropout: float = 0.1) -> None:
        super().__init__()
        self.layers = nn.Sequential(
            nn.Linear(embed_dims, hidden_dims),
            nn.ReLU(inplace=True),
            nn.Dropout(dropout),
            nn.Linear(hidden_dims, embed_dims),
            nn.Dropout(dropout),
        )
        for layer in self.layers:
            if isinstance(layer, nn.Linear):
                nn.init.xavier_uniform_(layer.weight)
                nn.init.zeros_(layer.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., C)`` -> ``(..., C)``."""
        return x + self.layers(x)


class CanBusEmbedding(nn.Module):
    """The ego pose and motion (``can_bus``, 18 numbers) as a ``C``-vector added to every BEV
    query: ``Linear(18, C/2), ReLU, Linear(C/2, C), ReLU, LayerNorm`` (the reference's)."""

    def __init__(self, embed_dims: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(CAN_BUS_SIZE, embed_dims // 2),
            nn.ReLU(inplace=True),
            nn.Linear(embed_dims // 2, embed_dims),
            nn.ReLU(inplace=True),
        )
        self.mlp.add_module("norm", nn.LayerNorm(embed_dims))

    def forward(self, can_bus: torch.Tensor) -> torch.Tensor:
        """``(B, 18)`` -> ``(B, 1, C)``."""
        return self.mlp(can_bus)[:, None, :]


class BEVEncoderLayer(nn.Module):
    """BEV self-attention, norm, GKT cross-attention, norm, FFN, norm (post-norm)."""

    def __init__(
        self,
        embed_dims: int,
        ffn_dims: int,
        num_cameras: int,
        pc_range: tuple[float, ...],
        bev_h: int,
        bev_w: int,
        pillar_z: tuple[float, ...],
        kernel: tuple[int, int],
        sa_heads: int,
        sa_points: int,
        dropout: float,
        self_attn: str = "temporal",
        gkt_sampling: str = "reference",
    ) -> None:
        super().__init__()
        self.bev_h, self.bev_w = bev_h, bev_w
        if self_attn == "temporal":
            self.self_attn: nn.Module = TemporalSelfAttention(
                embed_dims, sa_heads, sa_points, dropout=dropout
            )
        elif self_attn == "deformable":
            self.self_attn = DeformableAttention(embed_dims, sa_heads, sa_points, dropout)
        else:
            msg = f"self_attn must be 'temporal' or 'deformable', got {self_attn!r}"
            raise ValueError(msg)
        self.norm1 = nn.LayerNorm(embed_dims)
        self.cross_attn = GKTCrossAttention(
            embed_dims,
            num_cameras,
            pc_range,
            bev_h,
            bev_w,
            pillar_z,
            kernel,
            dropout,
            sampling=gkt_sampling,
        )
        self.norm2 = nn.LayerNorm(embed_dims)
        self.ffn = FFN(embed_dims, ffn_dims, dropout)
        self.norm3 = nn.LayerNorm(embed_dims)

    def forward(
        self,
        bev: torch.Tensor,
        bev_pos: torch.Tensor,
        ref_2d: torch.Tensor,
        features: torch.Tensor,
        lidar2img: torch.Tensor,
        image_size: tuple[int, int],
        camera_mask: torch.Tensor | None,
    ) -> torch.Tensor:
        """``bev (B, cells, C)`` -> ``(B, cells, C)``; ``ref_2d (B, cells, 2)`` normalised."""
        b, _, c = bev.shape
        if isinstance(self.self_attn, TemporalSelfAttention):
            bev = self.self_attn(bev, bev_pos, (self.bev_h, self.bev_w), ref_2d)
        else:
            value = bev.transpose(1, 2).reshape(b, c, self.bev_h, self.bev_w)
            bev = self.self_attn(bev, bev_pos, value, ref_2d)
        bev = self.norm1(bev)
        bev = self.norm2(
            self.cross_attn(bev, bev_pos, features, lidar2img, image_size, camera_mask)
        )
        return self.norm3(self.ffn(bev))


class BEVEncoder(nn.Module):
    """Learned BEV queries and positional encoding refined by GKT encoder layers.

    Args:
        embed_dims, ffn_dims: channels.
        num_cameras: trained cameras.
        pc_range: BEV range, metres.
        bev_h, bev_w: BEV grid (rows along y, columns along x).
        num_layers: encoder layers.
        pillar_z, kernel: GKT pillar points and kernel.
        sa_heads, sa_points: BEV self-attention heads and points.
        dropout: dropout.
        self_attn: ``temporal`` or ``deformable`` (``MapTRConfig.bev_self_attn``).
        gkt_sampling: ``reference`` or ``masked`` (``MapTRConfig.gkt_sampling``).
        use_can_bus: add the ego-motion embedding to the BEV queries.
    """

    def __init__(
        self,
        embed_dims: int,
        ffn_dims: int,
        num_cameras: int,
        pc_range: tuple[float, ...],
        bev_h: int,
        bev_w: int,
        num_layers: int = 1,
        pillar_z: tuple[float, ...] = (-1.5, -0.5, 0.5, 1.5),
        kernel: tuple[int, int] = (3, 5),
        sa_heads: int = 8,
        sa_points: int = 4,
        dropout: float = 0.1,
        self_attn: str = "temporal",
        gkt_sampling: str = "reference",
        use_can_bus: bool = True,
    ) -> None:
        super().__init__()
        self.bev_h, self.bev_w = bev_h, bev_w
        self.bev_embedding = nn.Embedding(bev_h * bev_w, embed_dims)
        self.positional_encoding = LearnedPositionalEncoding(bev_h, bev_w, embed_dims)
        self.can_bus = CanBusEmbedding(embed_dims) if use_can_bus else None
        _, xy_norm = bev_cell_centres(bev_h, bev_w, pc_range)
        self.register_buffer("ref_2d", xy_norm, persistent=False)
        self.layers = nn.ModuleList(
            BEVEncoderLayer(
                embed_dims,
                ffn_dims,
                num_cameras,
                pc_range,
                bev_h,
                bev_w,
                pillar_z,
                kernel,
                sa_heads,
                sa_points,
                dropout,
                self_attn,
                gkt_sampling,
            )
            for _ in range(num_layers)
        )

    def forward(
        self,
        features: torch.Tensor,
        lidar2img: torch.Tensor,
        image_size: tuple[int, int],
        camera_mask: torch.Tensor | None = None,
        can_bus: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Camera features ``(B, N_cam, C, Hf, Wf)`` -> BEV map ``(B, C, bev_h, bev_w)``.

        ``can_bus (B, 18)`` is required when the encoder has the ego-motion embedding and
        ignored otherwise.
        """
        b = features.shape[0]
        bev = self.bev_embedding.weight[None].expand(b, -1, -1).to(features.dtype)
        if self.can_bus is not None:
            if can_bus is None:
                msg = "this network embeds the ego motion: pass can_bus (B, 18)"
                raise ValueError(msg)
            bev = bev + self.can_bus(can_bus.to(features.device, torch.float32)).to(bev.dtype)
        bev_pos = self.positional_encoding()[None].to(features.dtype)
        ref_2d = self.ref_2d[None].expand(b, -1, -1)
        for layer in self.layers:
            bev = layer(bev, bev_pos, ref_2d, features, lidar2img, image_size, camera_mask)
        return bev.transpose(1, 2).reshape(b, -1, self.bev_h, self.bev_w)
