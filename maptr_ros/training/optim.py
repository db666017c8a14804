"""Optimiser and learning-rate schedule of the reference: AdamW, cosine with linear warm-up.

The schedule is a pure function of the optimiser step (``lr_factor``), applied by
``set_learning_rate`` before each step, so resuming needs nothing but the step count.
"""

from __future__ import annotations

import math

import torch
from torch import nn


def param_groups(
    model: nn.Module,
    lr: float,
    weight_decay: float,
    backbone_lr_mult: float = 0.1,
    backbone_prefix: str = "backbone.",
) -> list[dict]:
    """Two AdamW parameter groups: the image backbone at ``lr * backbone_lr_mult``, the rest.

    Every group keeps its multiplier in ``"lr_mult"`` for the schedule. Weight decay applies
    to all parameters, as in the reference.
    """
    backbone, rest = [], []
    for name, param in model.named_parameters():
        if not param.requires_grad:
            continue
        (backbone if name.startswith(backbone_prefix) else rest).append(param)
    groups = [
        {"params": rest, "lr": lr, "lr_mult": 1.0, "weight_decay": weight_decay},
        {
            "params": backbone,
            "lr": lr * backbone_lr_mult,
            "lr_mult": backbone_lr_mult,
            "weight_decay": weight_decay,
        },
    ]
    return [g for g in groups if g["params"]]


def build_optimizer(
    model: nn.Module, lr: float, weight_decay: float = 0.01, backbone_lr_mult: float = 0.1
) -> torch.optim.AdamW:
    """AdamW over ``param_groups``."""
    return torch.optim.AdamW(param_groups(model, lr, weight_decay, backbone_lr_mult), lr=lr)


def lr_factor(
    step: int,
    total_steps: int,
    warmup_steps: int = 500,
    warmup_ratio: float = 1.0 / 3.0,
    min_lr_ratio: float = 1e-3,
) -> float:
    """Learning-rate factor at optimiser step ``step`` (0-based).

    Cosine annealing from 1 to ``min_lr_ratio`` over ``total_steps``; during the first
    ``warmup_steps`` the factor is scaled linearly from ``warmup_ratio`` up to 1 (mmcv's
    linear warm-up on top of the cosine).
    """
    progress = min(step, total_steps) / max(total_steps, 1)
    factor = min_lr_ratio + (1.0 - min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))
    if step < warmup_steps:
        factor *= warmup_ratio + (1.0 - warmup_ratio) * step / warmup_steps
    return factor


def set_learning_rate(optimizer: torch.optim.Optimizer, base_lr: float, factor: float) -> float:
    """Set every group's lr to ``base_lr * factor * lr_mult``; returns ``base_lr * factor``."""
    for group in optimizer.param_groups:
        group["lr"] = base_lr * factor * group.get("lr_mult", 1.0)
    return base_lr * factor
