"""Checkpoints: everything to rebuild the model alone, and to resume training exactly.

A checkpoint is a plain dict saved with ``torch.save`` and loadable with
``torch.load(weights_only=True)``:

* ``model``: the state dict; ``config``: ``dataclasses.asdict`` of the ``MapTRConfig``;
  ``class_names``; ``normalization`` (pixel mean and std, image scale, input size, repeated
  from the config for readers that want them without the config class);
* training state: ``train_config``, ``optimizer``, ``scaler``, ``step`` (optimiser steps
  done), ``epoch`` and ``batch_in_epoch`` (where the data order continues), ``rng`` (one
  entry per rank: torch, CUDA, numpy and Python generator states,
  ``maptr_ros.training.rng_state``), ``best_map``.

This module reads and writes the file; ``maptr_ros.model.from_checkpoint`` checks that what
it holds builds a network (config, class names, weights).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import torch

from maptr_ros.classes import CLASS_NAMES

FORMAT_VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable, or does not fit what it is loaded into."""


def model_payload(model: torch.nn.Module, config: Any) -> dict[str, Any]:
    """The inference part of a checkpoint: weights, config, class names, normalisation."""
    cfg = dataclasses.asdict(config)
    return {
        "format_version": FORMAT_VERSION,
        "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "config": cfg,
        "class_names": list(CLASS_NAMES),
        "normalization": {
            "pixel_mean": list(cfg["pixel_mean"]),
            "pixel_std": list(cfg["pixel_std"]),
            "image_scale": float(cfg["image_scale"]),
            "input_size": list(cfg["input_size"]),
        },
    }


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write a checkpoint atomically (a temporary file renamed into place)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``; CheckpointError for a missing or bad file."""
    path = Path(path)
    if not path.is_file():
        msg = f"checkpoint not found: {path}"
        raise CheckpointError(msg)
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many types for truncated or foreign files
        msg = f"cannot read checkpoint {path}: not a valid maptr_ros checkpoint ({exc})"
        raise CheckpointError(msg) from None
    if not isinstance(ckpt, dict):
        msg = f"checkpoint {path} holds a {type(ckpt).__name__}, expected a dict"
        raise CheckpointError(msg)
    missing = [k for k in ("model", "config", "class_names") if k not in ckpt]
    if missing:
        msg = f"checkpoint {path} lacks {', '.join(missing)}: not a maptr_ros checkpoint"
        raise CheckpointError(msg)
    return ckpt
