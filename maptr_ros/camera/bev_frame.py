"""The frame a model's BEV grid lives in, relative to ``base_link``, as checkpoints record it.

The network predicts in a BEV frame with x to the right of the vehicle, y forward, z up
(``maptr_ros.frames``). Where that frame sits on the vehicle is part of the model: the grid's
range, the pillar heights of its encoder and the ground's height were all learnt in it.

* ``LIDAR_TOP_BEV``: nuScenes' ``LIDAR_TOP`` mounting (0.94 m ahead of ``base_link``, 1.84 m
  up, turned by about -90 degrees): the frame of every nuScenes-trained model, the shipped one
  and the converted official checkpoints included. A checkpoint that records no frame is one
  of those.
* ``BASE_LINK_BEV``: the grid of a model trained on an own rig: on ``base_link``'s origin
  (x right, y forward), raised by the nuScenes LiDAR's height so that the network's pillar
  heights and the ground's height in the grid (``GROUND_Z_BEV``) stay those of the nuScenes
  models, whose weights such a model may start from.

A checkpoint stores ``bev_frame = {name, translation, rotation}`` (``bev_frame_record``), the
pose of the grid in ``base_link`` (the rig's ``frame_id``); ``checkpoint_bev_frame`` reads it
back. The node therefore needs no TF frame for the grid: it is fixed to ``base_link``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from maptr_ros.camera.nuscenes_rig import LIDAR_NAME, NUSCENES_LIDAR, SensorCalibration
from maptr_ros.errors import MaptrError

#: nuScenes' LIDAR_TOP mounting: the BEV frame of nuScenes-trained models.
LIDAR_TOP_BEV: SensorCalibration = replace(NUSCENES_LIDAR, name=LIDAR_NAME)

_HALF = float(np.sqrt(0.5))
#: The BEV grid of a model trained on an own rig: base_link's origin turned by -90 degrees
#: about z (x right, y forward), at the nuScenes LiDAR's height.
BASE_LINK_BEV: SensorCalibration = SensorCalibration(
    "base_link", (0.0, 0.0, float(NUSCENES_LIDAR.translation[2])), (_HALF, 0.0, 0.0, -_HALF)
)


class BevFrameError(MaptrError, ValueError):
    """A checkpoint's ``bev_frame`` record that is not a pose."""


def bev_frame_record(bev: SensorCalibration) -> dict[str, Any]:
    """``{name, translation, rotation}`` of a BEV frame, as checkpoints store it."""
    return {
        "name": bev.name,
        "translation": [float(v) for v in bev.translation],
        "rotation": [float(v) for v in bev.rotation_wxyz],
    }


def checkpoint_bev_frame(ckpt: Mapping[str, Any]) -> SensorCalibration:
    """The BEV frame a checkpoint records (``LIDAR_TOP_BEV`` where it records none: the
    checkpoints written before the record were all trained on nuScenes' frame).

    Raises:
        BevFrameError: the record is not a name, a translation (3,) and a unit quaternion (4,).
    """
    record = ckpt.get("bev_frame")
    if record is None:
        return LIDAR_TOP_BEV
    try:
        translation = np.asarray(record["translation"], dtype=np.float64)
        rotation = np.asarray(record["rotation"], dtype=np.float64)
        name = str(record["name"])
    except (KeyError, TypeError, ValueError):
        msg = f"checkpoint bev_frame {record!r}: expected name, translation and rotation"
        raise BevFrameError(msg) from None
    fine = translation.shape == (3,) and rotation.shape == (4,)
    if not fine or not np.all(np.isfinite(translation)) or not np.all(np.isfinite(rotation)):
        msg = f"checkpoint bev_frame {record!r}: translation (3,) and rotation (4,) expected"
        raise BevFrameError(msg)
    if abs(np.linalg.norm(rotation) - 1.0) > 1e-3:
        msg = f"checkpoint bev_frame rotation {list(rotation)} is not a unit quaternion"
        raise BevFrameError(msg)
    return SensorCalibration(
        name,
        tuple(float(v) for v in translation),  # type: ignore[arg-type]
        tuple(float(v) for v in rotation),  # type: ignore[arg-type]
    )


def describe_bev_frame(bev: SensorCalibration) -> str:
    """``LIDAR_TOP (x, y, z m in base_link)``: how logs and diagnostics name a BEV frame."""
    x, y, z = bev.translation
    return f"{bev.name} ({x:.2f}, {y:.2f}, {z:.2f} m in base_link)"
