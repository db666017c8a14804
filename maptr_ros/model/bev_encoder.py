"""GKT 2D-to-BEV encoder: fixed-kernel cross-attention from BEV cells to camera features.

Each BEV cell has pillar anchors at a few heights (``pillar_z``); GKT head ``h`` uses anchor
``h``. An anchor projected by ``lidar2img`` into a camera that sees it (depth > 1e-5, inside
the padded image, camera not masked) selects the nearest pixel of the stride-32 feature map,
and a fixed ``rows x cols`` kernel of pixels around it (taps outside the feature map are
dropped). The tap weights are a softmax over the kernel computed from the BEV query; the
result is summed over the cameras that see the anchor and divided by their count.

Invalid taps are masked *before* the softmax, so the weights of every seeing camera sum to
one over its valid taps (border cells are not dimmed by missing taps).

Because a camera's feature map is tiny (6 x 10 pixels for nano), the whole attention is a
dense ``(cells, cameras * pixels)`` weight matrix per head, filled by a scatter of the tap
weights, followed by one batched matmul with the value features. No per-camera or per-tap
Python loop, no gathered ``(cameras, cells, heads, taps, channels)`` tensor. The matrix grows
with the grid: 4 x 3200 x 360 floats (18 MB) per sample for nano, but 4 x 20000 x 2250
(720 MB) for tiny, which is fine on a GPU and heavy on a CPU.
"""

from __future__ import annotations

import torch
from torch import nn

from maptr_ros.model.attention import DeformableAttention


def bev_cell_centres(
    bev_h: int, bev_w: int, pc_range: tuple[float, ...]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Centres of the BEV grid cells, row-major (row = y index, column = x index).

    Returns:
        ``(xy_metres (bev_h * bev_w, 2), xy_norm (bev_h * bev_w, 2))``.
    """
    ys = (torch.arange(bev_h, dtype=torch.float32) + 0.5) / bev_h
    xs = (torch.arange(bev_w, dtype=torch.float32) + 0.5) / bev_w
    yn, xn = torch.meshgrid(ys, xs, indexing="ij")
    xy_norm = torch.stack([xn.flatten(), yn.flatten()], -1)
    lo = torch.tensor(pc_range[0:2], dtype=torch.float32)
    size = torch.tensor(pc_range[3:5], dtype=torch.float32) - lo
    return xy_norm * size + lo, xy_norm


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


class GKTCrossAttention(nn.Module):
    """Geometry-guided kernel cross-attention from BEV queries to multi-camera features.

    Args:
        embed_dims: channels; split into one head per pillar anchor.
        num_cameras: trained cameras (for the camera embedding).
        pc_range: BEV range, metres.
        bev_h, bev_w: BEV grid.
        pillar_z: anchor heights in metres.
        kernel: ``(rows, cols)`` of the fixed kernel (odd sizes).
        dropout: dropout on the output before the residual.
    """

    def __init__(
        self,
        embed_dims: int,
        num_cameras: int,
        pc_range: tuple[float, ...],
        bev_h: int,
        bev_w: int,
        pillar_z: tuple[float, ...] = (-1.5, -0.5, 0.5, 1.5),
        kernel: tuple[int, int] = (3, 5),
        dropout: float = 0.1,
    ) -> None:
        super().__init__()
        self.embed_dims = embed_dims
        self.num_heads = len(pillar_z)
        kr, kc = kernel
        self.num_taps = kr * kc
        self.attention_weights = nn.Linear(embed_dims, self.num_heads * self.num_taps)
        self.value_proj = nn.Linear(embed_dims, embed_dims)
        self.output_proj = nn.Linear(embed_dims, embed_dims)
        self.cams_embeds = nn.Parameter(torch.empty(num_cameras, embed_dims))
        self.level_embeds = nn.Parameter(torch.empty(1, embed_dims))
        self.dropout = nn.Dropout(dropout)
        xy, _ = bev_cell_centres(bev_h, bev_w, pc_range)
        cells = xy.shape[0]
        z = torch.tensor(pillar_z, dtype=torch.float32)
        # Anchors (heads, cells, 4) in homogeneous BEV coordinates; head h uses height h.
        anchors = torch.cat(
            [
                xy[None].expand(self.num_heads, -1, -1),
                z[:, None, None].expand(-1, cells, -1),
                torch.ones(self.num_heads, cells, 1),
            ],
            -1,
        )
        self.register_buffer("anchors", anchors, persistent=False)
        self.kernel = (kr, kc)
        nn.init.normal_(self.cams_embeds)
        nn.init.normal_(self.level_embeds)
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        for lin in (self.value_proj, self.output_proj):
            nn.init.xavier_uniform_(lin.weight)
            nn.init.zeros_(lin.bias)

    def _neighbours(self, feat_h: int, feat_w: int, device: torch.device) -> torch.Tensor:
        """Kernel taps of every feature pixel: flat pixel index ``(Hf * Wf, taps)``, -1 outside."""
        kr, kc = self.kernel
        y = torch.arange(feat_h, device=device)[:, None, None, None]
        x = torch.arange(feat_w, device=device)[None, :, None, None]
        ty = y + (torch.arange(kr, device=device) - kr // 2)[:, None]  # (Hf, 1, kr, 1)
        tx = x + (torch.arange(kc, device=device) - kc // 2)[None, :]  # (1, Wf, 1, kc)
        inside = (ty >= 0) & (ty < feat_h) & (tx >= 0) & (tx < feat_w)
        index = torch.where(inside, ty * feat_w + tx, torch.full_like(ty * tx, -1))
        return index.reshape(feat_h * feat_w, kr * kc)

    def kernel_taps(
        self,
        lidar2img: torch.Tensor,
        image_size: tuple[int, int],
        feature_size: tuple[int, int],
        camera_mask: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Feature-map taps of every anchor in every camera.

        Args:
            lidar2img: ``(B, N_cam, 4, 4)`` BEV frame to padded-image pixels.
            image_size: padded image ``(H, W)`` in pixels.
            feature_size: feature map ``(Hf, Wf)``.
            camera_mask: ``(B, N_cam)`` bool or None (all cameras).

        Returns:
            ``(index, valid)``, both ``(B, heads, cells, N_cam, taps)``: the flat index into
            the ``N_cam * Hf * Wf`` feature pixels (arbitrary where invalid), and whether the
            tap exists (camera present, anchor in front and inside the image, tap inside the
            feature map).
        """
        n_cam = lidar2img.shape[1]
        img_h, img_w = image_size
        feat_h, feat_w = feature_size
        # Elementwise projection keeps float32 under autocast (pixels need the precision).
        l2i = lidar2img.float()[:, None, None, :, :3, :]  # (B, 1, 1, N, 3, 4)
        p = (l2i * self.anchors[None, :, :, None, None, :]).sum(-1)  # (B, heads, cells, N, 3)
        depth = p[..., 2]
        uv = p[..., :2] / depth.clamp(min=1e-5)[..., None]
        u, v = uv[..., 0], uv[..., 1]
        seen = (depth > 1e-5) & (u >= 0) & (u < img_w) & (v >= 0) & (v < img_h)
        if camera_mask is not None:
            seen = seen & camera_mask.bool()[:, None, None, :]
        # Nearest feature pixel: pixel k of the stride-s map covers image pixels [k*s, (k+1)*s).
        fx = (u * (feat_w / img_w)).floor().clamp(0, feat_w - 1).long()
        fy = (v * (feat_h / img_h)).floor().clamp(0, feat_h - 1).long()
        cam_offset = torch.arange(n_cam, device=lidar2img.device) * (feat_h * feat_w)
        centre = fy * feat_w + fx  # (B, heads, cells, N)
        taps = self._neighbours(feat_h, feat_w, lidar2img.device)[centre]  # (..., N, taps)
        valid = (taps >= 0) & seen[..., None]
        index = taps.clamp(min=0) + cam_offset[:, None]
        return index, valid

    def forward(
        self,
        query: torch.Tensor,
        query_pos: torch.Tensor,
        features: torch.Tensor,
        lidar2img: torch.Tensor,
        image_size: tuple[int, int],
        camera_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Cross-attend from BEV queries to camera features.

        Args:
            query: BEV queries ``(B, cells, C)``; also the residual.
            query_pos: ``(1 or B, cells, C)``.
            features: camera features ``(B, N_cam, C, Hf, Wf)``.
            lidar2img: ``(B, N_cam, 4, 4)``.
            image_size: padded image ``(H, W)``.
            camera_mask: ``(B, N_cam)`` bool or None.

        Returns:
            ``(B, cells, C)``.
        """
        b, cells, c = query.shape
        n_cam, feat_h, feat_w = features.shape[1], features.shape[3], features.shape[4]
        heads, taps = self.num_heads, self.num_taps
        index, valid = self.kernel_taps(lidar2img, image_size, (feat_h, feat_w), camera_mask)

        # Softmax over each camera's valid taps: exp once per (cell, head), masked per camera.
        logits = self.attention_weights(query + query_pos).float()
        logits = logits.view(b, cells, heads, taps).transpose(1, 2)  # (B, heads, cells, taps)
        exp = (logits - logits.amax(-1, keepdim=True)).exp()[:, :, :, None, :]
        exp = exp * valid  # (B, heads, cells, N, taps)
        total = exp.sum(-1)  # (B, heads, cells, N)
        count = valid.any(-1).sum(-1).clamp(min=1)  # cameras seeing the anchor
        scale = 1.0 / (total.clamp(min=1e-30) * count[..., None])
        weights = exp * scale[..., None]

        # Dense attention matrix (B, heads, cells, N_cam * Hf * Wf) filled by a scatter.
        attn = weights.new_zeros(b, heads, cells, n_cam * feat_h * feat_w)
        attn = attn.scatter_add(
            -1, index.view(b, heads, cells, n_cam * taps), weights.view(b, heads, cells, -1)
        )
        feats = features.flatten(3).transpose(2, 3)  # (B, N_cam, Hf*Wf, C)
        feats = feats + self.cams_embeds[:n_cam, None, :].to(feats.dtype)
        feats = feats + self.level_embeds.to(feats.dtype)
        value = self.value_proj(feats).reshape(b, n_cam * feat_h * feat_w, heads, c // heads)
        value = value.permute(0, 2, 1, 3)  # (B, heads, N_cam*Hf*Wf, C/heads)
        # Under bf16 autocast this matmul runs in bf16 (AMX); the weights are built in float32.
        out = torch.matmul(attn.to(value.dtype), value)  # (B, heads, cells, C/heads)
        out = out.permute(0, 2, 1, 3).reshape(b, cells, c).to(query.dtype)
        return query + self.dropout(self.output_proj(out))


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


class BEVEncoderLayer(nn.Module):
    """BEV deformable self-attention, norm, GKT cross-attention, norm, FFN, norm (post-norm)."""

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
    ) -> None:
        super().__init__()
        self.bev_h, self.bev_w = bev_h, bev_w
        self.self_attn = DeformableAttention(embed_dims, sa_heads, sa_points, dropout)
        self.norm1 = nn.LayerNorm(embed_dims)
        self.cross_attn = GKTCrossAttention(
            embed_dims, num_cameras, pc_range, bev_h, bev_w, pillar_z, kernel, dropout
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
        value = bev.transpose(1, 2).reshape(b, c, self.bev_h, self.bev_w)
        bev = self.norm1(self.self_attn(bev, bev_pos, value, ref_2d))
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
        pillar_z, kernel: GKT anchors and kernel.
        sa_heads, sa_points: BEV self-attention heads and points.
        dropout: dropout.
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
    ) -> None:
        super().__init__()
        self.bev_h, self.bev_w = bev_h, bev_w
        self.bev_embedding = nn.Embedding(bev_h * bev_w, embed_dims)
        self.positional_encoding = LearnedPositionalEncoding(bev_h, bev_w, embed_dims)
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
            )
            for _ in range(num_layers)
        )

    def forward(
        self,
        features: torch.Tensor,
        lidar2img: torch.Tensor,
        image_size: tuple[int, int],
        camera_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Camera features ``(B, N_cam, C, Hf, Wf)`` -> BEV map ``(B, C, bev_h, bev_w)``."""
        b = features.shape[0]
        bev = self.bev_embedding.weight[None].expand(b, -1, -1).to(features.dtype)
        bev_pos = self.positional_encoding()[None].to(features.dtype)
        ref_2d = self.ref_2d[None].expand(b, -1, -1)
        for layer in self.layers:
            bev = layer(bev, bev_pos, ref_2d, features, lidar2img, image_size, camera_mask)
        return bev.transpose(1, 2).reshape(b, -1, self.bev_h, self.bev_w)
