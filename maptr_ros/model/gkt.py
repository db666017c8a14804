"""GKT 2D-to-BEV cross-attention: fixed kernels of camera-feature pixels around projected pillars.

Each BEV cell has pillar points at a few heights (``pillar_z``); GKT head ``h`` uses point
``h``. A point projected by ``lidar2img`` into a camera selects a pixel of the feature map
and a fixed ``rows x cols`` kernel of pixels around it; the tap weights are a softmax over
the kernel computed from the BEV query; the result is summed over the cameras that see the
cell and divided by their count. Two ways to pick and weight the taps (``sampling``):

``reference`` (the reference network, what the official checkpoints need):
    a camera takes part for a cell when at least one of the cell's pillar points is
    visible (depth > 1e-5, strictly inside the padded image); then all its pillar points
    are used, also those behind the camera or outside the image (pixel = projection /
    max(depth, 1e-5)). Tap ``(dx, dy)`` is the pixel ``round(u * Wf / W + dx),
    round(v * Hf / H + dy)`` (half to even) clamped to the map, kernel index ``dx``-major;
    the softmax runs over all taps; weights come from the query without its position.
``masked`` (older maptr_ros models):
    visibility per pillar point; the centre pixel is the one covering the projection
    (floor), taps outside the feature map are dropped before the softmax, and the weights
    come from query + position.

Because a camera's feature map is tiny (6 x 10 pixels for nano), the whole attention is a
dense ``(cells, cameras * pixels)`` weight matrix per head, filled by a scatter of the tap
weights (taps clamped onto the same pixel add up), followed by one batched matmul with the
value features: no per-camera or per-tap Python loop. The matrix grows with the grid: 4 x
3200 x 360 floats (18 MB) per sample for nano, 4 x 20000 x 2250 (720 MB) for tiny. On the
CPU, where the fused kernels are built (``maptr_ros.model.kernels``), one pass gathers the
taps of the cameras that see each cell instead, with the softmax (over all taps for
``reference``, over each camera's valid taps for ``masked``); the dense matrix is the PyTorch
path and the kernel's oracle.
"""

from __future__ import annotations

import contextlib

import torch
from torch import nn

from maptr_ros.model.kernels import kernels_for

#: Smallest depth (metres along the optical axis) of a visible point, and the divisor floor.
DEPTH_EPS = 1e-5


def bev_cell_centres(
    bev_h: int, bev_w: int, pc_range: tuple[float, ...]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Centres of the BEV grid cells, row-major (row = y index from the rear, column = x
    index from the left), computed in float32 as the reference does.

    Returns:
        ``(xy_metres (bev_h * bev_w, 2), xy_norm (bev_h * bev_w, 2))``.
    """
    ys = torch.linspace(0.5, bev_h - 0.5, bev_h, dtype=torch.float32) / bev_h
    xs = torch.linspace(0.5, bev_w - 0.5, bev_w, dtype=torch.float32) / bev_w
    yn, xn = torch.meshgrid(ys, xs, indexing="ij")
    xy_norm = torch.stack([xn.flatten(), yn.flatten()], -1)
    lo = torch.tensor(pc_range[0:2], dtype=torch.float32)
    size = torch.tensor(pc_range[3:5], dtype=torch.float32) - lo
    return xy_norm * size + lo, xy_norm


class GKTCrossAttention(nn.Module):
    """Geometry-guided kernel cross-attention from BEV queries to multi-camera features.

    Args:
        embed_dims: channels; split into one head per pillar point.
        num_cameras: trained cameras (for the camera embedding).
        pc_range: BEV range, metres.
        bev_h, bev_w: BEV grid.
        pillar_z: pillar point heights in metres.
        kernel: ``(rows, cols)`` of the fixed kernel (odd sizes).
        dropout: dropout on the output before the residual.
        sampling: ``reference`` or ``masked`` (module docstring).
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
        sampling: str = "reference",
    ) -> None:
        super().__init__()
        if sampling not in ("reference", "masked"):
            msg = f"sampling must be 'reference' or 'masked', got {sampling!r}"
            raise ValueError(msg)
        self.sampling = sampling
        self.embed_dims = embed_dims
        self.num_heads = len(pillar_z)
        kr, kc = kernel
        self.kernel = (kr, kc)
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
        # Pillar points (heads, cells, 4) in homogeneous BEV coordinates; head h uses height h.
        anchors = torch.cat(
            [
                xy[None].expand(self.num_heads, -1, -1),
                z[:, None, None].expand(-1, cells, -1),
                torch.ones(self.num_heads, cells, 1),
            ],
            -1,
        )
        self.register_buffer("anchors", anchors, persistent=False)
        # Kernel offsets (taps, 2) as (dx, dy): dx-major for the reference, dy-major if masked.
        dy = torch.arange(kr) - kr // 2
        dx = torch.arange(kc) - kc // 2
        if sampling == "reference":
            offsets = torch.stack(torch.meshgrid(dx, dy, indexing="ij"), -1)
        else:
            offsets = torch.stack(torch.meshgrid(dx, dy, indexing="xy"), -1)
        self.register_buffer("tap_offsets", offsets.reshape(-1, 2), persistent=False)
        #: The last ``kernel_taps`` inputs and result (see ``remembered_taps``).
        self._taps_memo: tuple[tuple, tuple[torch.Tensor, torch.Tensor]] | None = None
        nn.init.normal_(self.cams_embeds)
        nn.init.normal_(self.level_embeds)
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        for lin in (self.value_proj, self.output_proj):
            nn.init.xavier_uniform_(lin.weight)
            nn.init.zeros_(lin.bias)

    def project(self, lidar2img: torch.Tensor, image_size: tuple[int, int]) -> tuple:
        """Pillar points in every camera, in float32 whatever the autocast.

        Args:
            lidar2img: ``(B, N_cam, 4, 4)`` BEV frame to padded-image pixels.
            image_size: padded image ``(H, W)``.

        Returns:
            ``(uv_norm (B, heads, cells, N_cam, 2), visible (B, heads, cells, N_cam))``:
            pixel coordinates divided by the image size (``projection / max(depth, eps)``,
            also for points behind the camera), and whether the point is in front of the
            camera and strictly inside the image.
        """
        img_h, img_w = image_size
        device = lidar2img.device.type
        no_autocast = (
            torch.autocast(device, enabled=False)
            if device in ("cpu", "cuda")
            else contextlib.nullcontext()  # the meta device of FLOP counting has no autocast
        )
        with no_autocast:
            l2i = lidar2img.float()[:, None, None, :, :, :]  # (B, 1, 1, N, 4, 4)
            pts = self.anchors[None, :, :, None, :, None]  # (1, heads, cells, 1, 4, 1)
            p = torch.matmul(l2i, pts).squeeze(-1)  # (B, heads, cells, N, 4)
            depth = p[..., 2]
            uv = p[..., :2] / torch.clamp(depth, min=DEPTH_EPS)[..., None]
            uv = uv / uv.new_tensor([img_w, img_h])
        u, v = uv[..., 0], uv[..., 1]
        visible = (depth > DEPTH_EPS) & (u > 0) & (u < 1) & (v > 0) & (v < 1)
        return uv, visible

    def kernel_taps(
        self,
        lidar2img: torch.Tensor,
        image_size: tuple[int, int],
        feature_size: tuple[int, int],
        camera_mask: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Feature-map taps of every pillar point in every camera.

        Args:
            lidar2img: ``(B, N_cam, 4, 4)`` BEV frame to padded-image pixels.
            image_size: padded image ``(H, W)`` in pixels.
            feature_size: feature map ``(Hf, Wf)``.
            camera_mask: ``(B, N_cam)`` bool or None (all cameras).

        Returns:
            ``(index, valid)``, both ``(B, heads, cells, N_cam, taps)``: the flat index into
            the ``N_cam * Hf * Wf`` feature pixels (arbitrary where invalid), and whether the
            tap takes part (``reference``: the camera is present and sees the cell;
            ``masked``: the camera is present, the point is visible and the tap lies inside
            the feature map).
        """
        n_cam = lidar2img.shape[1]
        feat_h, feat_w = feature_size
        if self.sampling == "reference":
            uv, visible = self.project(lidar2img, image_size)
            if camera_mask is not None:
                visible = visible & camera_mask.bool()[:, None, None, :]
            dx = self.tap_offsets[:, 0].to(uv.dtype)
            dy = self.tap_offsets[:, 1].to(uv.dtype)
            fx = torch.round(uv[..., 0:1] * feat_w + dx).clamp(0, feat_w - 1).long()
            fy = torch.round(uv[..., 1:2] * feat_h + dy).clamp(0, feat_h - 1).long()
            seen = visible.any(1, keepdim=True)  # any pillar point of the cell
            valid = seen[..., None].expand(-1, self.num_heads, -1, -1, self.num_taps)
        else:
            fx, fy, valid = self._masked_taps(lidar2img, image_size, feature_size, camera_mask)
        cam_offset = torch.arange(n_cam, device=lidar2img.device) * (feat_h * feat_w)
        index = fy * feat_w + fx + cam_offset[:, None]
        return index, valid

    def remembered_taps(
        self,
        lidar2img: torch.Tensor,
        image_size: tuple[int, int],
        feature_size: tuple[int, int],
        camera_mask: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``kernel_taps``, remembered for the last inputs while no gradients are taken.

        The taps depend on the camera geometry and mask only, not on the images: a fixed rig
        (the node, a replayed bag, the benchmark) gives the same ``lidar2img`` every frame,
        so inference computes them once. Equal inputs give the same tensors; any other
        ``lidar2img``, mask or size computes them anew. Training, tracing and compiling always
        compute them.
        """
        if torch.is_grad_enabled() or torch.jit.is_tracing() or torch.compiler.is_compiling():
            return self.kernel_taps(lidar2img, image_size, feature_size, camera_mask)
        key = (lidar2img, tuple(image_size), tuple(feature_size), camera_mask)
        memo = self._taps_memo
        if memo is not None and _same_inputs(memo[0], key):
            return memo[1]
        taps = self.kernel_taps(lidar2img, image_size, feature_size, camera_mask)
        mask = None if camera_mask is None else camera_mask.clone()
        self._taps_memo = ((lidar2img.clone(), key[1], key[2], mask), taps)
        return taps

    def _masked_taps(
        self,
        lidar2img: torch.Tensor,
        image_size: tuple[int, int],
        feature_size: tuple[int, int],
        camera_mask: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Tap pixels ``(fx, fy)`` and validity of ``masked`` sampling, each
        ``(B, heads, cells, N_cam, taps)``."""
        img_h, img_w = image_size
        feat_h, feat_w = feature_size
        # Elementwise projection keeps float32 under autocast (pixels need the precision).
        l2i = lidar2img.float()[:, None, None, :, :3, :]  # (B, 1, 1, N, 3, 4)
        p = (l2i * self.anchors[None, :, :, None, None, :]).sum(-1)  # (B, heads, cells, N, 3)
        depth = p[..., 2]
        uv = p[..., :2] / depth.clamp(min=DEPTH_EPS)[..., None]
        u, v = uv[..., 0], uv[..., 1]
        seen = (depth > DEPTH_EPS) & (u >= 0) & (u < img_w) & (v >= 0) & (v < img_h)
        if camera_mask is not None:
            seen = seen & camera_mask.bool()[:, None, None, :]
        # Pixel k of the stride-s map covers image pixels [k * s, (k + 1) * s).
        cx = (u * (feat_w / img_w)).floor().clamp(0, feat_w - 1).long()[..., None]
        cy = (v * (feat_h / img_h)).floor().clamp(0, feat_h - 1).long()[..., None]
        fx, fy = cx + self.tap_offsets[:, 0], cy + self.tap_offsets[:, 1]
        inside = (fx >= 0) & (fx < feat_w) & (fy >= 0) & (fy < feat_h)
        valid = inside & seen[..., None]
        return fx.clamp(0, feat_w - 1), fy.clamp(0, feat_h - 1), valid

    def tap_weights(
        self, query: torch.Tensor, query_pos: torch.Tensor, valid: torch.Tensor
    ) -> torch.Tensor:
        """Weights ``(B, heads, cells, N_cam, taps)`` of every tap, already divided by the
        number of cameras that see the cell (zero where a tap does not take part)."""
        b, cells, _ = query.shape
        heads, taps = self.num_heads, self.num_taps
        source = query if self.sampling == "reference" else query + query_pos
        logits = self.attention_weights(source).float()
        logits = logits.view(b, cells, heads, taps).transpose(1, 2)  # (B, heads, cells, taps)
        if self.sampling == "reference":
            seen = valid[..., 0]  # (B, heads, cells, N), equal over heads
            count = seen[:, :1].sum(-1, keepdim=True).clamp(min=1)  # (B, 1, cells, 1)
            weights = logits.softmax(-1)[:, :, :, None, :] * (seen / count)[..., None]
            return weights
        # Softmax over each camera's valid taps: exp once per (cell, head), masked per camera.
        exp = (logits - logits.amax(-1, keepdim=True)).exp()[:, :, :, None, :]
        exp = exp * valid  # (B, heads, cells, N, taps)
        total = exp.sum(-1)  # (B, heads, cells, N)
        count = valid.any(-1).sum(-1).clamp(min=1)  # cameras seeing the point
        scale = 1.0 / (total.clamp(min=1e-30) * count[..., None])
        return exp * scale[..., None]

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
            query_pos: ``(1 or B, cells, C)`` (used by ``masked`` sampling only).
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
        index, valid = self.remembered_taps(lidar2img, image_size, (feat_h, feat_w), camera_mask)
        feats = features.flatten(3).transpose(2, 3)  # (B, N_cam, Hf*Wf, C)
        feats = feats + self.cams_embeds[:n_cam, None, :].to(feats.dtype)
        feats = feats + self.level_embeds.to(feats.dtype)
        value = self.value_proj(feats).reshape(b, n_cam * feat_h * feat_w, c)
        ext = kernels_for(value, query, query_pos)
        if ext is not None and value.dtype in (torch.float32, torch.bfloat16):
            # Fused gather: only the taps of the cameras that see a cell are read.
            if self.sampling == "reference":
                seen = valid[:, 0, :, :, 0]  # (B, cells, N_cam), equal over heads and taps
                scale = seen / seen.sum(-1, keepdim=True).clamp(min=1)
                out = ext.gkt_reference(value, index, self.attention_weights(query), scale)
            else:  # the softmax over each camera's valid taps in the pass, too
                logits = self.attention_weights(query + query_pos)
                out = ext.gkt_masked(value, index, valid, logits)
            return query + self.dropout(self.output_proj(out.to(query.dtype)))
        weights = self.tap_weights(query, query_pos, valid)

        # Dense attention matrix (B, heads, cells, N_cam * Hf * Wf) filled by a scatter.
        attn = weights.new_zeros(b, heads, cells, n_cam * feat_h * feat_w)
        attn.scatter_add_(
            -1, index.view(b, heads, cells, n_cam * taps), weights.view(b, heads, cells, -1)
        )
        value = value.view(b, n_cam * feat_h * feat_w, heads, c // heads).permute(0, 2, 1, 3)
        # (B, heads, N_cam*Hf*Wf, C/heads). Under bf16 autocast this matmul runs in bf16 (AMX);
        # the weights are built in float32.
        out = torch.matmul(attn.to(value.dtype), value)  # (B, heads, cells, C/heads)
        out = out.permute(0, 2, 1, 3).reshape(b, cells, c).to(query.dtype)
        return query + self.dropout(self.output_proj(out))


def _same_tensor(a: torch.Tensor | None, b: torch.Tensor | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return a.shape == b.shape and a.dtype == b.dtype and a.device == b.device and torch.equal(a, b)


def _same_inputs(a: tuple, b: tuple) -> bool:
    """Equal ``(lidar2img, image_size, feature_size, camera_mask)`` keys."""
    return a[1:3] == b[1:3] and _same_tensor(a[0], b[0]) and _same_tensor(a[3], b[3])
