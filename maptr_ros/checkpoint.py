"""Checkpoints: everything to rebuild the model alone, and to resume training exactly.

A checkpoint is a plain dict saved with ``torch.save`` and loadable with
``torch.load(weights_only=True)``:

* ``model``: the state dict; ``config``: ``dataclasses.asdict`` of the ``MapTRConfig``;
  ``class_names``; ``bev_frame``: the pose of the BEV grid in ``base_link``
  (``maptr_ros.camera.bev_frame``; absent in older files: nuScenes' ``LIDAR_TOP``); ``rig``:
  the rig a model was trained for (``maptr_ros.camera.rig_calibration.rig_record``; absent:
  the nuScenes rig); ``normalization`` (pixel mean and std, image scale, input size, repeated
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
import hashlib
import os
import re
import warnings
from pathlib import Path
from typing import Any

import torch

from maptr_ros.camera.bev_frame import LIDAR_TOP_BEV, bev_frame_record
from maptr_ros.camera.nuscenes_rig import SensorCalibration
from maptr_ros.camera.rig_calibration import RigCalibration, rig_record
from maptr_ros.classes import CLASS_NAMES
from maptr_ros.errors import MaptrError

FORMAT_VERSION = 1


class CheckpointError(MaptrError, RuntimeError):
    """A checkpoint is missing, unreadable, or does not fit what it is loaded into."""


def checkpoint_sha256(path: str | Path) -> str:
    """SHA-256 of a checkpoint file's bytes, hex (the model id, the int8 cache key and a
    converted checkpoint's origin all name a file by it)."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def unreadable_reason(path: str | Path, error: BaseException) -> str:
    """Why ``torch.load(weights_only=True)`` refused a file, in a few words; never torch's
    advice to retry with ``weights_only=False`` (which would run the file's code)."""
    if isinstance(error, OSError):
        return error.strerror or type(error).__name__
    if Path(path).stat().st_size == 0:
        return "the file is empty"
    text = str(error)
    foreign = re.search(r"GLOBAL (\S+) was not an allowed global", text)
    if foreign:
        return f"it names {foreign[1]}, which a checkpoint may not hold"
    if isinstance(error, EOFError) or "zip archive" in text or "central directory" in text:
        return "the file is truncated or corrupt"
    return "not a file torch.save wrote"


def load_weights_only(path: Path, map_location: str | torch.device = "cpu") -> Any:
    """``torch.load(path, weights_only=True)`` without torch's warnings on stderr; the
    exception of a file torch cannot read passes through (see ``unreadable_reason``)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # e.g. "Detected pickle protocol 4" on foreign files
        return torch.load(path, map_location=map_location, weights_only=True)


def model_payload(
    model: torch.nn.Module,
    config: Any,
    bev_frame: SensorCalibration = LIDAR_TOP_BEV,
    rig: RigCalibration | None = None,
) -> dict[str, Any]:
    """The inference part of a checkpoint: weights, config, class names, normalisation, the
    BEV frame and (for a model of an own rig) the rig."""
    cfg = dataclasses.asdict(config)
    payload = {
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
        "bev_frame": bev_frame_record(bev_frame),
    }
    if rig is not None:
        payload["rig"] = rig_record(rig)
    return payload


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
    if path.is_dir():
        msg = f"checkpoint {path} is a folder, not a file"
        raise CheckpointError(msg)
    if not path.is_file():
        msg = f"checkpoint not found: {path}"
        raise CheckpointError(msg)
    try:
        ckpt = load_weights_only(path, map_location)
    except Exception as exc:  # torch raises many types for truncated or foreign files
        reason = unreadable_reason(path, exc)
        msg = f"{path}: not a maptr_ros checkpoint (cannot read it: {reason})"
        raise CheckpointError(msg) from None
    if not isinstance(ckpt, dict):
        msg = f"{path}: not a maptr_ros checkpoint (it holds a {type(ckpt).__name__})"
        raise CheckpointError(msg)
    missing = [k for k in ("model", "config", "class_names") if k not in ckpt]
    if missing:
        msg = f"checkpoint {path} lacks {', '.join(missing)}: not a maptr_ros checkpoint"
        raise CheckpointError(msg)
    return ckpt
