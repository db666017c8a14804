"""Network configurations as frozen dataclasses: ``nano`` (the reference), ``tiny`` and ``small``.

A config holds only what builds the network and prepares its input; it round-trips through
``dataclasses.asdict`` so that a checkpoint can store it as a plain dict
(``MapTRConfig.from_dict(d)`` or ``MapTRConfig(**d)``: lists come back as tuples).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES, IMAGE_HEIGHT, IMAGE_WIDTH
from maptr_ros.camera.preprocess import PIXEL_MEAN, PIXEL_STD, RESIZE_FILTERS
from maptr_ros.classes import NUM_CLASSES
from maptr_ros.errors import MaptrError
from maptr_ros.frames import PC_RANGE
from maptr_ros.geometry import NUM_POINTS


class ModelConfigError(MaptrError, ValueError):
    """A network config that does not exist or whose values do not fit together."""


@dataclass(frozen=True)
class MapTRConfig:
    """Everything that defines one MapTR network and the images it expects.

    Attributes:
        name: config name (``nano``, ``tiny``, ``small`` or a user's own).
        backbone_depth: ResNet depth, 18, 34 or 50.
        backbone_stages: ResNet stages used, 4 (features at stride 32, the reference) or 3
            (stride 16: twice the feature resolution for small inputs, and cheaper).
        image_scale: factor applied to the 1600x900 camera images before padding.
        input_size: padded network input ``(H, W)`` in pixels, multiples of 32.
        pixel_mean, pixel_std: RGB normalisation on the 0-255 scale.
        resize_filter: how camera images are scaled to the network's size
            (``maptr_ros.camera.preprocess.resize_image``): ``bilinear``, the reference's,
            or ``area``, what ``small`` and the older maptr_ros models were trained on.
        camera_names: the trained cameras (1 to N); the network's camera dimension follows
            this order. The nuScenes six by default; a rig's cameras for a model of an own
            rig (``maptr-train --rig``, ``MapTRConfig.for_rig``).
        pc_range: BEV range ``(x_min, y_min, z_min, x_max, y_max, z_max)`` in metres.
        bev_h, bev_w: BEV grid cells along y (rows) and x (columns).
        embed_dims: channels of image features, BEV map and queries.
        ffn_dims: hidden width of every feed-forward block.
        num_queries: instance queries N.
        num_points: point queries per instance Nv.
        num_decoder_layers: decoder layers; each has its own heads.
        num_encoder_layers: GKT encoder layers.
        num_classes: map classes.
        pillar_z: heights (metres, BEV frame) of the pillar anchors; one GKT head per anchor.
        gkt_kernel: GKT kernel ``(rows, cols)`` of feature-map pixels around each anchor.
        bev_sa_heads, bev_sa_points: BEV deformable self-attention heads and points.
        dec_sa_heads: decoder self-attention heads.
        dec_ca_heads, dec_ca_points: decoder deformable cross-attention heads and points.
        dropout: dropout of attention outputs and feed-forward blocks.
        attn_dropout: dropout of the decoder self-attention probabilities. On CPU any value
            above 0 makes ``scaled_dot_product_attention`` fall back to its slow math path
            (a dropout mask of queries x queries): set 0 for CPU training.
        freeze_backbone_bn: keep backbone BatchNorm statistics and affine fixed (pretrained use).
        use_can_bus: add an MLP embedding of the ego pose and motion (the reference's
            ``can_bus`` vector, ``maptr_ros.can_bus``) to every BEV query.
        bev_self_attn: the encoder's BEV self-attention. ``temporal``: the reference's
            TemporalSelfAttention with two queue slots and no previous BEV (offsets from the
            query concatenated with query + position). ``deformable``: one deformable
            attention on query + position (the compact variant of older maptr_ros models).
        gkt_sampling: how GKT picks its kernel pixels. ``reference``: as the reference
            network (the kernel around the rounded projection of every pillar point of a
            cell that a camera sees, clamped to the feature map, softmax over all taps,
            weights from the query alone). ``masked``: per pillar point visibility, taps
            outside the map dropped before the softmax, weights from query + position.

    Checkpoints written before a field existed load with that field's ``LEGACY`` value, so
    an older model keeps the network it was trained as.
    """

    name: str = "nano"
    backbone_depth: int = 18
    backbone_stages: int = 4
    image_scale: float = 0.2
    input_size: tuple[int, int] = (192, 320)
    pixel_mean: tuple[float, float, float] = PIXEL_MEAN
    pixel_std: tuple[float, float, float] = PIXEL_STD
    resize_filter: str = "bilinear"
    camera_names: tuple[str, ...] = CAMERA_NAMES
    pc_range: tuple[float, float, float, float, float, float] = PC_RANGE
    bev_h: int = 80
    bev_w: int = 40
    embed_dims: int = 256
    ffn_dims: int = 512
    num_queries: int = 100
    num_points: int = NUM_POINTS
    num_decoder_layers: int = 2
    num_encoder_layers: int = 1
    num_classes: int = NUM_CLASSES
    pillar_z: tuple[float, ...] = (-1.5, -0.5, 0.5, 1.5)
    gkt_kernel: tuple[int, int] = (3, 5)
    bev_sa_heads: int = 8
    bev_sa_points: int = 4
    dec_sa_heads: int = 4
    dec_ca_heads: int = 8
    dec_ca_points: int = 4
    dropout: float = 0.1
    attn_dropout: float = 0.1
    freeze_backbone_bn: bool = False
    use_can_bus: bool = True
    bev_self_attn: str = "temporal"
    gkt_sampling: str = "reference"
    dec_self_attn: str = "full"
    num_one2many: int = 0
    aux_bev_seg: bool = False
    aux_pv_seg: bool = False
    aux_depth: bool = False

    def __post_init__(self) -> None:
        # Checkpoints store the config as a plain dict; sequences may come back as lists.
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, list):
                object.__setattr__(self, f.name, tuple(value))
        _check_camera_names(self.camera_names)
        h, w = self.input_size
        if h % 32 or w % 32:
            msg = f"input_size {self.input_size} must be multiples of 32 (the backbone stride)"
            raise ModelConfigError(msg)
        if self.embed_dims % len(self.pillar_z):
            msg = f"embed_dims {self.embed_dims} must split into {len(self.pillar_z)} GKT heads"
            raise ModelConfigError(msg)
        if self.embed_dims % 2:
            msg = f"embed_dims {self.embed_dims} must be even (row/column BEV encoding)"
            raise ModelConfigError(msg)
        if self.backbone_stages not in (3, 4):
            msg = f"backbone_stages must be 3 or 4, got {self.backbone_stages}"
            raise ModelConfigError(msg)
        if self.resize_filter not in RESIZE_FILTERS:
            msg = f"resize_filter must be one of {RESIZE_FILTERS}, got {self.resize_filter!r}"
            raise ModelConfigError(msg)
        if self.bev_self_attn not in BEV_SELF_ATTN:
            msg = f"bev_self_attn must be one of {BEV_SELF_ATTN}, got {self.bev_self_attn!r}"
            raise ModelConfigError(msg)
        if self.gkt_sampling not in GKT_SAMPLING:
            msg = f"gkt_sampling must be one of {GKT_SAMPLING}, got {self.gkt_sampling!r}"
            raise ModelConfigError(msg)
        if self.dec_self_attn not in ("full", "decoupled"):
            msg = f"dec_self_attn must be 'full' or 'decoupled', got {self.dec_self_attn!r}"
            raise ModelConfigError(msg)
        if self.num_one2many < 0:
            msg = f"num_one2many must be >= 0, got {self.num_one2many}"
            raise ModelConfigError(msg)
        if self.backbone_depth not in (18, 34, 50):
            msg = f"backbone_depth must be 18, 34 or 50, got {self.backbone_depth}"
            raise ModelConfigError(msg)

    @property
    def has_dense_heads(self) -> bool:
        """True if any training-only dense head is enabled."""
        return self.aux_bev_seg or self.aux_pv_seg or self.aux_depth

    def for_inference(self) -> MapTRConfig:
        """The config without its training-only parts (one-to-many queries, dense heads):
        the network that ``maptr_ros.training.release`` ships."""
        return self.replace(num_one2many=0, aux_bev_seg=False, aux_pv_seg=False, aux_depth=False)

    @property
    def num_cameras(self) -> int:
        """Number of trained cameras."""
        return len(self.camera_names)

    @property
    def image_size(self) -> tuple[int, int]:
        """``(width, height)`` of the camera images the network sees: nuScenes' 1600 x 900
        scaled by ``image_scale`` (before padding to ``input_size``), whatever size a dataset
        stores them at (synthetic datasets are often written smaller)."""
        return round(IMAGE_WIDTH * self.image_scale), round(IMAGE_HEIGHT * self.image_scale)

    @property
    def feature_stride(self) -> int:
        """Pixels per image feature: 32 with all four ResNet stages, 16 with three."""
        return 2 ** (self.backbone_stages + 1)

    @property
    def feature_size(self) -> tuple[int, int]:
        """Image feature map ``(H, W)``."""
        s = self.feature_stride
        return self.input_size[0] // s, self.input_size[1] // s

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MapTRConfig:
        """Rebuild a config from ``dataclasses.asdict`` output; unknown keys raise
        ModelConfigError, missing ones newer than the writer take their ``LEGACY`` value."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            msg = f"unknown MapTRConfig fields: {', '.join(unknown)}"
            raise ModelConfigError(msg)
        return cls(**{**LEGACY, **d})

    def replace(self, **changes: Any) -> MapTRConfig:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def for_rig(self, camera_names: Sequence[str]) -> MapTRConfig:
        """The config for a rig of these cameras (``RigCalibration.camera_names``): only the
        camera count and order change (the per-camera embedding has one row per camera)."""
        return self.replace(camera_names=tuple(camera_names))


def _check_camera_names(names: tuple[str, ...]) -> None:
    """ModelConfigError unless ``names`` are one or more distinct strings."""
    if not names or len(set(names)) != len(names) or not all(isinstance(n, str) for n in names):
        msg = f"camera_names must be one or more distinct names, got {list(names)}"
        raise ModelConfigError(msg)


BEV_SELF_ATTN: tuple[str, ...] = ("temporal", "deformable")
GKT_SAMPLING: tuple[str, ...] = ("reference", "masked")

#: Values of the fields added after the first checkpoints were written: what a config dict
#: without them meant.
LEGACY: dict[str, Any] = {
    "use_can_bus": False,
    "bev_self_attn": "deformable",
    "gkt_sampling": "masked",
    "dec_self_attn": "full",
    "num_one2many": 0,
    "aux_bev_seg": False,
    "aux_pv_seg": False,
    "aux_depth": False,
    "resize_filter": "area",
}

#: MapTR-nano as the reference config ``maptr_nano_r18_110e``.
NANO = MapTRConfig()

#: MapTR-tiny: R50, 0.5-scale images (800x450 padded to 800x480), BEV 200x100, 6 layers.
TINY = MapTRConfig(
    name="tiny",
    backbone_depth=50,
    image_scale=0.5,
    input_size=(480, 800),
    bev_h=200,
    bev_w=100,
    num_queries=50,
    num_decoder_layers=6,
    dec_sa_heads=8,
)

#: A config that trains on a couple of CPU cores (about 0.2 s per sample for forward and
#: backward in bf16, batch 2): the first three stages of R18 on 0.12-scale images (192x108
#: padded to 192x128; stride-16 features, 8x12 per camera: the stride-32 map would be 4x6,
#: too coarse to place lines), a 1.5 m BEV grid of 40x20 cells, 128 channels, 50 queries,
#: 2 decoder layers, no attention-probability dropout (it forces the slow attention path on
#: CPU). It keeps the compact encoder and the area filter (``LEGACY``) that the shipped
#: default model has.
SMALL = MapTRConfig(
    name="small",
    backbone_depth=18,
    backbone_stages=3,
    image_scale=0.12,
    input_size=(128, 192),
    bev_h=40,
    bev_w=20,
    embed_dims=128,
    ffn_dims=256,
    num_queries=50,
    num_decoder_layers=2,
    bev_sa_heads=4,
    dec_ca_heads=4,
    attn_dropout=0.0,
    **LEGACY,
)

CONFIGS: dict[str, MapTRConfig] = {c.name: c for c in (NANO, TINY, SMALL)}


def get_config(name: str | MapTRConfig | dict[str, Any]) -> MapTRConfig:
    """Return a config by name (``nano``, ``tiny``, ``small``), pass one through, or rebuild one
    from a dict; raises ModelConfigError for an unknown name."""
    if isinstance(name, MapTRConfig):
        return name
    if isinstance(name, dict):
        return MapTRConfig.from_dict(name)
    try:
        return CONFIGS[name]
    except KeyError:
        msg = f"unknown model config {name!r}; expected one of {', '.join(CONFIGS)}"
        raise ModelConfigError(msg) from None
