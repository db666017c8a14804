"""One optimiser step, one training epoch, and validation.

``train_step`` takes the ``accum`` micro-batches of one optimiser step at once, so that
their losses share one normaliser (the group's GT count, averaged over the ranks): the
accumulated gradient then equals the gradient of one large batch.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn
from tqdm import tqdm

from maptr_ros.elements import MapElement
from maptr_ros.evaluation import evaluate
from maptr_ros.model.losses import SetCriterion, count_positives
from maptr_ros.model.postprocess import postprocess
from maptr_ros.model.targets import batch_targets
from maptr_ros.runtime.device_policy import auto_precision, precision_dtype
from maptr_ros.training.config import TrainConfigError
from maptr_ros.training.distributed import all_gather_objects
from maptr_ros.training.optim import lr_factor, set_learning_rate

Batch = dict[str, Any]


@dataclass(frozen=True)
class AmpSettings:
    """Mixed precision: the autocast dtype (None for fp32) and whether to scale losses."""

    device_type: str
    dtype: torch.dtype | None = None

    @property
    def use_scaler(self) -> bool:
        """fp16 needs loss scaling; bf16 and fp32 do not."""
        return self.dtype == torch.float16

    def autocast(self) -> contextlib.AbstractContextManager:
        """The autocast context of this setting (a no-op for fp32)."""
        if self.dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device_type, dtype=self.dtype)


def resolve_amp(precision: str, device: torch.device) -> AmpSettings:
    """``auto``: ``maptr_ros.runtime.device_policy.auto_precision`` (on CUDA bf16 when
    supported, else fp16; on a CPU bf16 where it computes bf16 natively, else fp32)."""
    if precision == "auto":
        precision = auto_precision(device.type)
    if precision == "fp16" and device.type != "cuda":
        msg = "fp16 training needs a CUDA device; use bf16 or fp32 on the CPU"
        raise TrainConfigError(msg)
    return AmpSettings(device.type, precision_dtype(precision))


@dataclass
class TrainState:
    """Progress of a run, stored in checkpoints."""

    step: int = 0
    epoch: int = 0
    batch_in_epoch: int = 0
    best_map: float | None = None
    #: Wall-clock seconds spent in training steps over the whole run, resumes included
    #: (validation, checkpoint saving and time the process was stopped by SIGSTOP or Ctrl-Z
    #: not counted: that step counts at the previous step's time): the x axis of mAP
    #: against time. A checkpoint written before this clock existed resumes it from 0.
    train_seconds: float = 0.0


@dataclass
class StepSettings:
    """What ``train_one_epoch`` needs besides the model and the data."""

    base_lr: float
    total_steps: int
    warmup_steps: int
    warmup_ratio: float
    min_lr_ratio: float
    grad_clip: float
    accum: int
    amp: AmpSettings
    device: torch.device
    distributed: bool = False
    show_progress: bool = True
    extra: dict[str, Any] = field(default_factory=dict)


def move_batch(batch: Batch, device: torch.device) -> Batch:
    """Tensors (and lists of tensors) of a collated batch onto ``device``."""
    out: Batch = {}
    for key, value in batch.items():
        if isinstance(value, Tensor):
            out[key] = value.to(device, non_blocking=True)
        elif isinstance(value, list) and value and isinstance(value[0], Tensor):
            out[key] = [v.to(device, non_blocking=True) for v in value]
        else:
            out[key] = value
    return out


def _forward(model: nn.Module, batch: Batch, amp: AmpSettings) -> tuple[Tensor, Tensor]:
    with amp.autocast():
        cls_logits, pts = model(
            batch["images"], batch["lidar2img"], batch["camera_mask"], batch.get("can_bus")
        )
    return cls_logits.float(), pts.float()


def _forward_train(model: nn.Module, batch: Batch, amp: AmpSettings) -> dict[str, Tensor]:
    with amp.autocast():
        outputs = model(
            batch["images"],
            batch["lidar2img"],
            batch["camera_mask"],
            batch.get("can_bus"),
            train_outputs=True,
        )
    return {key: value.float() for key, value in outputs.items()}


def train_step(
    model: nn.Module,
    criterion: SetCriterion,
    micro_batches: list[Batch],
    optimizer: torch.optim.Optimizer,
    scaler: torch.amp.GradScaler | None,
    settings: StepSettings,
) -> dict[str, float]:
    """Forward, backward and one optimiser step over ``micro_batches`` (already on device).

    Returns the unweighted losses summed over the micro-batches (each micro-batch is
    normalised by the whole group's positives), ``loss`` (the weighted total) and
    ``grad_norm``.
    """
    all_targets = [t for mb in micro_batches for t in batch_targets(mb)]
    num_pos = count_positives(all_targets, settings.device)
    optimizer.zero_grad(set_to_none=True)
    logged: dict[str, float] = {}
    for i, mb in enumerate(micro_batches):
        last = i == len(micro_batches) - 1
        sync = contextlib.nullcontext()
        if settings.distributed and not last and hasattr(model, "no_sync"):
            sync = model.no_sync()
        with sync:
            outputs = _forward_train(model, mb, settings.amp)
            losses = criterion.training_losses(
                outputs, mb, num_pos, dense_scale=1.0 / len(micro_batches)
            )
            total = criterion.weighted_total(losses)
            (scaler.scale(total) if scaler is not None else total).backward()
        for key, value in {"loss": total, **losses}.items():
            logged[key] = logged.get(key, 0.0) + float(value.detach())
    if scaler is not None:
        scaler.unscale_(optimizer)
    params = [p for g in optimizer.param_groups for p in g["params"] if p.grad is not None]
    max_norm = settings.grad_clip if settings.grad_clip > 0 else math.inf
    grad_norm = torch.nn.utils.clip_grad_norm_(params, max_norm)
    if scaler is not None:
        scaler.step(optimizer)
        scaler.update()
    elif torch.isfinite(grad_norm):
        optimizer.step()
    logged["grad_norm"] = float(grad_norm)
    return logged


def grouped(loader: Iterable[Batch], size: int) -> Iterator[list[Batch]]:
    """Consecutive groups of ``size`` batches (an incomplete last group is dropped)."""
    group: list[Batch] = []
    for batch in loader:
        group.append(batch)
        if len(group) == size:
            yield group
            group = []


def steps_this_epoch(
    num_batches: int | None, accum: int, step: int, total_steps: int
) -> int | None:
    """Optimiser steps the coming epoch will take: its batches, cut where the schedule ends.

    ``num_batches`` is what the loader still yields this epoch (None when it has no length);
    ``step`` the steps already done. The progress bar's total, so that a ``--max-steps``
    run that ends mid-epoch shows the time to its end, not to the epoch's.
    """
    if num_batches is None:
        return None
    return max(0, min(num_batches // accum, total_steps - step))


def train_one_epoch(
    model: nn.Module,
    criterion: SetCriterion,
    loader: Iterable[Batch],
    optimizer: torch.optim.Optimizer,
    scaler: torch.amp.GradScaler | None,
    state: TrainState,
    settings: StepSettings,
    after_step: Callable[[dict[str, float]], bool],
) -> bool:
    """Train until the loader is exhausted or ``after_step`` asks to stop.

    ``after_step(metrics)`` runs after every optimiser step (with ``state`` already
    advanced; ``metrics`` holds the losses, ``lr``, ``grad_norm`` and ``data_wait_s``, the
    seconds spent waiting for the loader) and returns True to stop. Returns whether the
    epoch was stopped early.
    """
    model.train()
    num_batches = len(loader) if hasattr(loader, "__len__") else None
    steps_left = steps_this_epoch(num_batches, settings.accum, state.step, settings.total_steps)
    bar = tqdm(
        total=steps_left,
        desc=f"epoch {state.epoch + 1}",
        disable=not settings.show_progress,
        dynamic_ncols=True,
        leave=False,
    )
    batches = iter(grouped(loader, settings.accum))
    try:
        while True:
            # Time spent waiting for the loader: near zero unless data loading is the bottleneck.
            wait_start = time.perf_counter()
            group = next(batches, None)
            if group is None:
                break
            data_wait_s = time.perf_counter() - wait_start
            factor = lr_factor(
                state.step,
                settings.total_steps,
                settings.warmup_steps,
                settings.warmup_ratio,
                settings.min_lr_ratio,
            )
            lr = set_learning_rate(optimizer, settings.base_lr, factor)
            micro = [move_batch(b, settings.device) for b in group]
            metrics = train_step(model, criterion, micro, optimizer, scaler, settings)
            metrics["lr"] = lr
            metrics["data_wait_s"] = data_wait_s
            state.step += 1
            state.batch_in_epoch += settings.accum
            bar.update(1)
            bar.set_postfix(loss=f"{metrics['loss']:.3f}", lr=f"{lr:.2e}")
            if after_step(metrics):
                return True
    finally:
        bar.close()
    return False


@torch.inference_mode()
def predict_loader(
    model: nn.Module,
    loader: Iterable[Batch],
    device: torch.device,
    amp: AmpSettings,
    pc_range: tuple[float, ...],
    show_progress: bool = True,
) -> tuple[dict[str, list[MapElement]], dict[str, list[MapElement]]]:
    """Predictions and ground truth by sample token over a loader, gathered on all ranks."""
    was_training = model.training
    model.eval()
    preds: dict[str, list[MapElement]] = {}
    gts: dict[str, list[MapElement]] = {}
    for raw in tqdm(loader, desc="validation", disable=not show_progress, leave=False):
        batch = move_batch(raw, device)
        cls_logits, pts = _forward(model, batch, amp)
        for token, elems, gt in zip(
            batch["sample_token"],
            postprocess(cls_logits, pts, pc_range),
            batch["gt_elements"],
            strict=True,
        ):
            preds[token] = elems
            gts[token] = gt
    model.train(was_training)
    merged_preds: dict[str, list[MapElement]] = {}
    merged_gts: dict[str, list[MapElement]] = {}
    for part_preds, part_gts in all_gather_objects((preds, gts)):
        merged_preds.update(part_preds)
        merged_gts.update(part_gts)
    return merged_preds, merged_gts


def evaluate_map(
    preds: dict[str, list[MapElement]], gts: dict[str, list[MapElement]]
) -> tuple[float, dict[str, float]]:
    """Chamfer mAP and per-class AP (percent) with ``maptr_ros.evaluation.evaluate``.

    Returns ``(mAP, {"AP_<class>": AP})``.
    """
    result = evaluate(preds, gts)
    per_class = {
        f"AP_{name}": float(ap)
        for name, ap in zip(result.class_names, result.class_ap_pct, strict=True)
    }
    return float(result.map_pct), per_class
