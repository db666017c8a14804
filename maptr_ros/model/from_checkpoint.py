"""The network a checkpoint holds, checked once for every reader: the ``Predictor``,
training's resume and ``--init-weights``, ``maptr-convert --check`` and the release tool.

``maptr_ros.checkpoint`` reads the file; this module checks what it holds against this
package: a valid ``MapTRConfig`` (of the expected name, if one is asked for), the package's
class list, and weights that fit the config exactly. Every failure is a ``CheckpointError``
whose message names the file.

It also reads what a checkpoint says about the vehicle: the frame its BEV grid lives in
(``model_bev_frame``) and the rig it was trained for (``model_rig``), and adapts weights of
one rig to a network of another (``camera_weights``: the per-camera embeddings are the
only weights whose shape follows the camera count).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from maptr_ros.camera.bev_frame import BevFrameError, checkpoint_bev_frame
from maptr_ros.camera.nuscenes_rig import SensorCalibration
from maptr_ros.camera.rig_calibration import (
    CalibrationError,
    RigCalibration,
    nuscenes_rig,
    rig_from_record,
)
from maptr_ros.checkpoint import CheckpointError, load_checkpoint
from maptr_ros.classes import CLASS_NAMES
from maptr_ros.model.config import MapTRConfig
from maptr_ros.model.maptr import MapTR, build_model


def checkpoint_config(
    ckpt: Mapping[str, Any], path: str | Path, expected_name: str | None = None
) -> MapTRConfig:
    """The network config a checkpoint was written with.

    Args:
        ckpt: the checkpoint's contents (``maptr_ros.checkpoint.load_checkpoint``).
        path: the file it came from, for the messages.
        expected_name: if given, the config name the checkpoint must have been trained with.

    Raises:
        CheckpointError: the stored config is invalid, or its name is not ``expected_name``.
    """
    stored = dict(ckpt["config"])
    origin = ckpt.get("origin")
    if isinstance(origin, Mapping) and origin.get("official") and "resize_filter" not in stored:
        # Official weights were trained on the reference's bilinear resize, whenever
        # maptr-convert wrote them (before the field existed: its LEGACY value is ours).
        stored["resize_filter"] = "bilinear"
    try:
        config = MapTRConfig.from_dict(stored)
    except (TypeError, ValueError) as exc:
        msg = f"checkpoint {path} holds an invalid model config: {exc}"
        raise CheckpointError(msg) from None
    if expected_name is not None and config.name != expected_name:
        msg = f"checkpoint {path} was trained with config {config.name!r}, not {expected_name!r}"
        raise CheckpointError(msg)
    return config


def check_class_names(ckpt: Mapping[str, Any], path: str | Path) -> None:
    """CheckpointError unless the checkpoint predicts this package's classes, in its order."""
    if tuple(ckpt["class_names"]) != CLASS_NAMES:
        msg = (
            f"checkpoint {path} predicts classes {list(ckpt['class_names'])}"
            f", this package {list(CLASS_NAMES)}"
        )
        raise CheckpointError(msg)


def load_weights(model: MapTR, ckpt: Mapping[str, Any], path: str | Path) -> None:
    """Load a checkpoint's weights into ``model``, every tensor placed (strict).

    Raises:
        CheckpointError: a key is missing or unexpected, or a tensor has the wrong shape.
    """
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as exc:
        msg = (
            f"checkpoint {path}: weights do not fit config "
            f"{model.config.name!r}: {str(exc).splitlines()[0]}"
        )
        raise CheckpointError(msg) from None


def load_network(
    path: str | Path, expected_name: str | None = None
) -> tuple[MapTR, dict[str, Any]]:
    """The network of a checkpoint file (on the CPU, in training mode) and the file's
    contents, after every check of this module.

    Raises:
        CheckpointError: the file is missing, unreadable or not a maptr_ros checkpoint, or
            what it holds does not fit (see ``checkpoint_config``, ``check_class_names``,
            ``load_weights``).
    """
    ckpt = load_checkpoint(path)
    config = checkpoint_config(ckpt, path, expected_name)
    check_class_names(ckpt, path)
    model = build_model(config)
    load_weights(model, ckpt, path)
    return model, ckpt


#: Suffix of the weights with one row per camera of the network (``MapTRConfig.camera_names``).
CAMERA_WEIGHT_SUFFIX = "cams_embeds"


def model_bev_frame(ckpt: Mapping[str, Any], path: str | Path) -> SensorCalibration:
    """The pose of a checkpoint's BEV grid in ``base_link`` (``checkpoint_bev_frame``:
    nuScenes' ``LIDAR_TOP`` where the file records none); CheckpointError for a bad record."""
    try:
        return checkpoint_bev_frame(ckpt)
    except BevFrameError as exc:
        msg = f"checkpoint {path}: {exc}"
        raise CheckpointError(msg) from None


def model_rig(ckpt: Mapping[str, Any], config: MapTRConfig, path: str | Path) -> RigCalibration:
    """The rig a checkpoint's model was trained for, with the checkpoint's BEV frame: the
    recorded one (``maptr-train --rig``), else the nuScenes rig's cameras of the config.

    Raises:
        CheckpointError: the recorded rig is not a rig, or its cameras are not the config's.
    """
    bev = model_bev_frame(ckpt, path)
    record = ckpt.get("rig")
    if record is None:
        rig = nuscenes_rig()
        cameras = {c: rig.cameras[c] for c in config.camera_names if c in rig.cameras}
        return RigCalibration(rig.frame_id, bev, cameras)
    try:
        rig = rig_from_record(record, f"checkpoint {path} rig")
    except CalibrationError as exc:
        raise CheckpointError(str(exc)) from None
    if rig.camera_names != tuple(config.camera_names):
        msg = (
            f"checkpoint {path}: its rig's cameras {list(rig.camera_names)} are not its "
            f"network's {list(config.camera_names)}"
        )
        raise CheckpointError(msg)
    return rig.with_bev(bev)


def camera_weights(
    stored: Mapping[str, torch.Tensor],
    own: Mapping[str, torch.Tensor],
    stored_cameras: tuple[str, ...],
    own_cameras: tuple[str, ...],
) -> tuple[dict[str, torch.Tensor], list[str]]:
    """Per-camera weights of a checkpoint for a network of other cameras.

    A camera of ``own_cameras`` that ``stored_cameras`` has (by name) keeps its stored row;
    the others keep ``own``'s (fresh) rows.

    Returns:
        The adapted tensors (only the per-camera keys), and one line per key saying which
        cameras were re-initialised (empty where every camera was found).
    """
    weights, report = {}, []
    for key, value in stored.items():
        if not key.endswith(CAMERA_WEIGHT_SUFFIX) or key not in own:
            continue
        fresh = own[key].detach().clone()
        kept = []
        for i, name in enumerate(own_cameras):
            if name in stored_cameras:
                fresh[i] = value[stored_cameras.index(name)].to(fresh)
                kept.append(name)
        weights[key] = fresh
        new = [name for name in own_cameras if name not in kept]
        if new:
            report.append(
                f"{key} {tuple(value.shape)} -> {tuple(fresh.shape)}: re-initialised for "
                f"cameras {', '.join(new)} (not cameras of the checkpoint)"
                + (f"; kept {', '.join(kept)}" if kept else "")
            )
    return weights, report
