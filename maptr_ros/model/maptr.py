"""The MapTR network: backbone, neck, GKT BEV encoder and map decoder; ``build_model``."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from maptr_ros.can_bus import fallback_can_bus
from maptr_ros.model.aux_heads import DenseHeads
from maptr_ros.model.backbone import ResNet
from maptr_ros.model.bev_encoder import BEVEncoder
from maptr_ros.model.config import MapTRConfig, get_config
from maptr_ros.model.decoder import MapDecoder
from maptr_ros.model.neck import FPN

#: Prefix of the training-only dense heads' weights in a state dict (``MapTR.dense_heads``).
DENSE_HEADS_PREFIX = "dense_heads."


class MapTR(nn.Module):
    """Online vectorized HD map network (MapTR with a GKT encoder).

    The camera dimension follows ``config.camera_names``; any subset of those cameras can be
    used through ``camera_mask``: a masked camera's image never reaches the output (it is
    zeroed before the backbone and its features get no attention weight).

    Args:
        config: the network config.
    """

    def __init__(self, config: MapTRConfig) -> None:
        super().__init__()
        self.config = config
        c = config.embed_dims
        self.backbone = ResNet(
            config.backbone_depth,
            freeze_bn=config.freeze_backbone_bn,
            num_stages=config.backbone_stages,
        )
        self.neck = FPN(self.backbone.out_channels, c)
        self.encoder = BEVEncoder(
            c,
            config.ffn_dims,
            config.num_cameras,
            config.pc_range,
            config.bev_h,
            config.bev_w,
            num_layers=config.num_encoder_layers,
            pillar_z=config.pillar_z,
            kernel=config.gkt_kernel,
            sa_heads=config.bev_sa_heads,
            sa_points=config.bev_sa_points,
            dropout=config.dropout,
            self_attn=config.bev_self_attn,
            gkt_sampling=config.gkt_sampling,
            use_can_bus=config.use_can_bus,
        )
        self.decoder = MapDecoder(
            c,
            config.ffn_dims,
            config.num_queries,
            config.num_points,
            config.num_decoder_layers,
            config.num_classes,
            sa_heads=config.dec_sa_heads,
            ca_heads=config.dec_ca_heads,
            ca_points=config.dec_ca_points,
            dropout=config.dropout,
            attn_dropout=config.attn_dropout,
            self_attn=config.dec_self_attn,
            num_one2many=config.num_one2many,
        )
        self.dense_heads = (
            DenseHeads(
                c, config.num_classes, config.aux_bev_seg, config.aux_pv_seg, config.aux_depth
            )
            if config.has_dense_heads
            else None
        )

    def _channels_last(self) -> bool:
        weight = self.backbone.conv1.weight
        return weight.is_contiguous(memory_format=torch.channels_last)

    def extract_features(self, images: torch.Tensor) -> torch.Tensor:
        """Images ``(B, N_cam, 3, H, W)`` -> features ``(B, N_cam, C, Hf, Wf)``
        (``config.feature_size``)."""
        b, n_cam = images.shape[:2]
        x = images.flatten(0, 1)
        if self._channels_last():
            # A model moved to channels-last gets channels-last images (faster convs on CPU).
            x = x.contiguous(memory_format=torch.channels_last)
        feats = self.neck(self.backbone(x))
        return feats.reshape(b, n_cam, *feats.shape[1:])

    def can_bus_input(self, can_bus: torch.Tensor | None, batch: int) -> torch.Tensor | None:
        """The ``(B, 18)`` ego-motion input the encoder gets: None for a network without the
        embedding, the fallback (at rest, heading 0: ``maptr_ros.can_bus.fallback_can_bus``)
        where none is given, else ``can_bus`` as float32."""
        if not self.config.use_can_bus:
            return None
        device = self.encoder.bev_embedding.weight.device
        if can_bus is None:
            return torch.from_numpy(fallback_can_bus()).float().to(device).expand(batch, -1)
        return can_bus.to(device, torch.float32).reshape(batch, -1)

    def bev_features(
        self,
        images: torch.Tensor,
        lidar2img: torch.Tensor,
        camera_mask: torch.Tensor | None = None,
        can_bus: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """BEV map ``(B, C, bev_h, bev_w)`` (rows along y, columns along x)."""
        return self._encode(images, lidar2img, camera_mask, can_bus)[1]

    def _encode(
        self,
        images: torch.Tensor,
        lidar2img: torch.Tensor,
        camera_mask: torch.Tensor | None,
        can_bus: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(image features (B, N_cam, C, Hf, Wf), BEV (B, C, bev_h, bev_w))``."""
        n_cam = images.shape[1]
        if not torch.jit.is_tracing() and n_cam > self.config.num_cameras:
            msg = f"got {n_cam} cameras, the config has {self.config.num_cameras}"
            raise ValueError(msg)
        if camera_mask is not None:
            keep = camera_mask.bool()[:, :, None, None, None]
            images = torch.where(keep, images, torch.zeros_like(images))
        feats = self.extract_features(images)
        image_size = (images.shape[-2], images.shape[-1])
        can_bus = self.can_bus_input(can_bus, images.shape[0])
        return feats, self.encoder(feats, lidar2img, image_size, camera_mask, can_bus)

    def forward(
        self,
        images: torch.Tensor,
        lidar2img: torch.Tensor,
        camera_mask: torch.Tensor | None = None,
        can_bus: torch.Tensor | None = None,
        train_outputs: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor] | dict[str, torch.Tensor]:
        """Predict map elements (``train_outputs``: the dict of ``forward_train`` instead).

        Args:
            images: ``(B, N_cam, 3, H, W)`` normalised RGB, padded to multiples of 32. Camera
                ``i`` gets the camera embedding of ``config.camera_names[i]``: pass the trained
                cameras in that order and mask the missing ones (a shorter camera dimension
                means its first ``N_cam`` cameras).
            lidar2img: ``(B, N_cam, 4, 4)`` BEV frame to padded-image pixels.
            camera_mask: ``(B, N_cam)`` bool, True where the camera is present; None = all.
            can_bus: ``(B, 18)`` ego pose and motion (``maptr_ros.can_bus``; the reference's
                layout, first-frame zeroing applied) for networks with ``use_can_bus``;
                None = at rest with heading 0. Ignored by networks without it.

        Returns:
            ``cls_logits (L, B, N, num_classes)`` and ``pts_norm (L, B, N, Nv, 2)``, one entry
            per decoder layer (``[-1]`` is the final one); points are sigmoid outputs in
            normalised BEV coordinates ``(x, y)``.
        """
        if train_outputs:
            return self.forward_train(images, lidar2img, camera_mask, can_bus)
        bev = self.bev_features(images, lidar2img, camera_mask, can_bus)
        return self.decoder(bev)

    def forward_train(
        self,
        images: torch.Tensor,
        lidar2img: torch.Tensor,
        camera_mask: torch.Tensor | None = None,
        can_bus: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Everything the training losses need, as a dict.

        ``cls_logits (L, B, N, K)`` and ``pts (L, B, N, Nv, 2)`` of the one-to-one queries (as
        ``forward``); with one-to-many queries also ``cls_logits_one2many`` and
        ``pts_one2many`` (``M`` instances); with dense heads their logits (``bev_seg``,
        ``pv_seg``, ``depth``, see ``DenseHeads``). Call it through ``forward(...,
        train_outputs=True)`` under DDP, so that the wrapper sees the forward pass.
        """
        feats, bev = self._encode(images, lidar2img, camera_mask, can_bus)
        with_one2many = self.config.num_one2many > 0
        cls_logits, pts = self.decoder(bev, with_one2many=with_one2many)
        n = self.config.num_queries
        out = {"cls_logits": cls_logits[:, :, :n], "pts": pts[:, :, :n]}
        if with_one2many:
            out["cls_logits_one2many"] = cls_logits[:, :, n:]
            out["pts_one2many"] = pts[:, :, n:]
        if self.dense_heads is not None:
            out.update(self.dense_heads(bev, feats))
        return out


def build_model(config: str | MapTRConfig | dict[str, Any]) -> MapTR:
    """Build a randomly initialised MapTR from a config name, object or ``asdict`` dict."""
    return MapTR(get_config(config))
