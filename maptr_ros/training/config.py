"""The training configuration: one frozen dataclass, stored in every checkpoint."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from maptr_ros.errors import MaptrError
from maptr_ros.runtime.device_policy import PRECISION_CHOICES

#: Reference AdamW learning rates per model config (total batch 192 in the reference).
DEFAULT_LR: dict[str, float] = {"nano": 4e-3, "tiny": 6e-4, "small": 4e-3}
#: For configs not listed above.
FALLBACK_LR: float = 6e-4

PRECISIONS: tuple[str, ...] = PRECISION_CHOICES
PERMUTATION_GROUPS: tuple[str, ...] = ("full", "v2", "fixed")


class TrainConfigError(MaptrError, ValueError):
    """An invalid combination of training settings."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything one training run depends on.

    Attributes:
        model: model config name (``maptr_ros.model.config``).
        dataroot: dataset root (nuScenes layout, real or synthetic).
        extra_train_dataroots: more dataset roots (same ``version``) whose ``train_split``
            joins the training set; validation stays on ``dataroot``'s ``val_split``. For
            more training scenes without moving the validation scenes.
        out: run directory (checkpoints, metrics, plots).
        version: dataset version folder under ``dataroot``.
        train_split, val_split: split names; an empty ``val_split`` disables validation.
        epochs: passes over the training split; the schedule spans them all.
        batch_size: samples per process and micro-batch.
        accum: micro-batches accumulated per optimiser step (global batch =
            ``batch_size * accum * world_size``).
        lr: base learning rate; ``None`` picks ``DEFAULT_LR`` for the model.
        weight_decay, backbone_lr_mult, grad_clip: AdamW decay, backbone lr factor, max
            gradient norm (0 disables clipping).
        warmup_steps, warmup_ratio, min_lr_ratio: the cosine schedule with linear warm-up.
        precision: ``auto`` (bf16 on CPUs with native bf16, else fp32; bf16 on CUDA if
            supported else fp16), ``fp32``,
            ``bf16`` or ``fp16`` (CUDA only, with loss scaling).
        cls_weight, pts_weight, dir_weight: loss (and matching) weights.
        permutation_group: GT orders of closed elements (``fixed`` is the ablation).
        dropout: overrides the model config's dropout when set.
        freeze_backbone_bn: overrides the model config's ``freeze_backbone_bn`` when set.
        sync_bn: under DDP on CUDA, synchronise backbone BatchNorm statistics over the ranks
            (SyncBatchNorm needs CUDA; CPU ranks normalise their own micro-batches).
        augment: random training augmentations of the dataset (photometric, GridMask).
        camera_robust: with ``augment``, also the camera-appearance augmentations
            (``maptr_ros.data.augment.CAMERA_ROBUST``: source resolution, JPEG quality, blur,
            exposure, white balance, noise), for models meant for any camera.
        num_workers: DataLoader worker processes per rank.
        seed: seeds model init, data order and dropout.
        device: ``auto``, ``cpu``, ``cuda`` or ``cuda:N``.
        log_every: optimiser steps between metrics-log lines.
        ckpt_every: optimiser steps between ``last.pt`` saves (0: only at epoch ends).
        keep_every: epochs between kept ``epoch_NNN.pt`` copies (0: none).
        val_every: epochs between validations.
        init_weights: start from this checkpoint's (or released model's) weights, with a new
            optimiser and schedule: to train a model further, or fine-tune it on other data.
        rig: a rig file (``maptr_ros.camera.rig_calibration.load_rig``): the network takes
            its cameras, in its order, and the checkpoints record it and its BEV frame
            (``base_link``'s grid unless the file says ``bev_frame``). None: the nuScenes rig
            (the config's cameras, BEV frame nuScenes' ``LIDAR_TOP``). With ``init_weights``
            of another rig, the per-camera weights of cameras the checkpoint lacks start
            fresh (said on stderr).
        stop_after: stop (and save) after this many optimiser steps in total, for
            time-boxed runs; the schedule still follows ``epochs``.
        max_steps: the schedule's length in optimiser steps, instead of ``epochs`` whole
            epochs (the last epoch is cut short; it still ends with a validation).
        one2many: extra instance queries trained by one-to-many matching (MapTRv2's hybrid
            matching: 300 beside 50); 0 = off. Training only: inference never runs them.
        one2many_k: how often the GT is repeated for them (MapTRv2: 6).
        one2many_weight: factor of their losses relative to the one-to-one losses (1).
        decoupled_attn: the decoder's decoupled self-attention (across instances, then
            within each), for new models.
        bev_seg_weight, pv_seg_weight, depth_weight: weights of the dense auxiliary losses
            (MapTRv2: 1, 2, 3); a weight above 0 adds its training-only head.
    """

    model: str = "nano"
    dataroot: str = ""
    extra_train_dataroots: tuple[str, ...] = ()
    out: str = ""
    version: str = "v1.0-trainval"
    train_split: str = "train"
    val_split: str = "val"
    epochs: int = 24
    batch_size: int = 2
    accum: int = 1
    lr: float | None = None
    weight_decay: float = 0.01
    backbone_lr_mult: float = 0.1
    grad_clip: float = 50.0
    warmup_steps: int = 500
    warmup_ratio: float = 1.0 / 3.0
    min_lr_ratio: float = 1e-3
    precision: str = "auto"
    cls_weight: float = 2.0
    pts_weight: float = 5.0
    dir_weight: float = 0.005
    permutation_group: str = "full"
    dropout: float | None = None
    freeze_backbone_bn: bool | None = None
    sync_bn: bool = True
    augment: bool = True
    camera_robust: bool = False
    num_workers: int = 2
    seed: int = 0
    device: str = "auto"
    log_every: int = 10
    ckpt_every: int = 500
    keep_every: int = 0
    val_every: int = 1
    stop_after: int | None = None
    max_steps: int | None = None
    init_weights: str | None = None
    rig: str | None = None
    one2many: int = 0
    one2many_k: int = 6
    one2many_weight: float = 1.0
    decoupled_attn: bool = False
    bev_seg_weight: float = 0.0
    pv_seg_weight: float = 0.0
    depth_weight: float = 0.0

    def __post_init__(self) -> None:
        # Checkpoints and the CLI hand lists; the frozen config keeps a tuple.
        object.__setattr__(self, "extra_train_dataroots", tuple(self.extra_train_dataroots))
        if self.precision not in PRECISIONS:
            msg = f"precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}"
            raise TrainConfigError(msg)
        if self.permutation_group not in PERMUTATION_GROUPS:
            msg = (
                f"permutation_group must be one of {', '.join(PERMUTATION_GROUPS)}, "
                f"got {self.permutation_group!r}"
            )
            raise TrainConfigError(msg)
        for name in ("one2many", "bev_seg_weight", "pv_seg_weight", "depth_weight"):
            if getattr(self, name) < 0:
                msg = f"{name} must be >= 0, got {getattr(self, name)}"
                raise TrainConfigError(msg)
        for name in ("epochs", "batch_size", "accum", "log_every", "one2many_k"):
            if getattr(self, name) < 1:
                msg = f"{name} must be at least 1, got {getattr(self, name)}"
                raise TrainConfigError(msg)

    @property
    def base_lr(self) -> float:
        """The learning rate, with the per-model default filled in."""
        return self.lr if self.lr is not None else DEFAULT_LR.get(self.model, FALLBACK_LR)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict for checkpoints."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        """Rebuild from ``to_dict`` output, ignoring fields this version does not know."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})

    @property
    def dense_weights(self) -> dict[str, float]:
        """Weights of the enabled dense losses, by loss name."""
        weights = {
            "loss_bev_seg": self.bev_seg_weight,
            "loss_pv_seg": self.pv_seg_weight,
            "loss_depth": self.depth_weight,
        }
        return {k: w for k, w in weights.items() if w > 0}

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)
