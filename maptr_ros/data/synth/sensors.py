"""The synthetic rig: the nuScenes cameras and LiDAR (or a rig file's cameras and BEV frame)
with a small per-scene calibration jitter."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maptr_ros.camera.nuscenes_rig import (
    CAMERA_NAMES,
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    NUSCENES_CAMERAS,
    NUSCENES_LIDAR,
    SensorCalibration,
)
from maptr_ros.camera.rig_calibration import RigCalibration
from maptr_ros.frames import matrix_to_quaternion, quaternion_to_matrix, transform_from_pose


@dataclass(frozen=True)
class CameraModel:
    """A camera of one scene, for the images as written.

    Attributes:
        name: channel name (nuScenes', or the rig file's camera name).
        translation: ``(3,)`` sensor to ego, metres.
        rotation_wxyz: ``(4,)`` sensor to ego quaternion.
        K: ``(3, 3)`` intrinsics of the written image (full-resolution intrinsics times scale).
        width, height: written image size, pixels.
    """

    name: str
    translation: np.ndarray
    rotation_wxyz: np.ndarray
    K: np.ndarray
    width: int
    height: int

    @property
    def T_ego_from_cam(self) -> np.ndarray:
        """4x4 transform from the optical frame to the ego frame."""
        return transform_from_pose(self.translation, self.rotation_wxyz)


def _small_rotation(rng: np.random.Generator, sigma_rad: float) -> np.ndarray:
    w = rng.normal(0.0, sigma_rad, 3)
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    axis = w / angle
    q = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])
    return quaternion_to_matrix(q)


def rig_cameras(rig: RigCalibration | None) -> dict[str, SensorCalibration]:
    """The cameras a synthetic dataset renders, in channel order: the rig's, else nuScenes'."""
    if rig is None:
        return {name: NUSCENES_CAMERAS[name] for name in CAMERA_NAMES}
    return dict(rig.cameras)


def scene_cameras(
    rng: np.random.Generator, image_scale: float, rig: RigCalibration | None = None
) -> dict[str, CameraModel]:
    """The cameras of a scene: the rig's (None: nuScenes') mountings and intrinsics with a
    jitter (1.5 cm, 0.3 deg, 0.5 %), images ``image_scale`` times the rig's resolution."""
    out = {}
    for name, cal in rig_cameras(rig).items():
        width, height = round(cal.width * image_scale), round(cal.height * image_scale)
        t = np.asarray(cal.translation) + rng.normal(0.0, 0.015, 3)
        rot = _small_rotation(rng, np.deg2rad(0.3)) @ quaternion_to_matrix(cal.rotation_wxyz)
        k = cal.camera_matrix.copy()
        k[0, 0] *= 1.0 + float(np.clip(rng.normal(0.0, 0.005), -0.012, 0.012))
        k[1, 1] = k[0, 0]
        k[0, 2] += rng.normal(0.0, 3.0)
        k[1, 2] += rng.normal(0.0, 3.0)
        k[:2] *= image_scale
        out[name] = CameraModel(name, t, matrix_to_quaternion(rot), k, width, height)
    return out


def rescaled_camera(
    camera: CameraModel,
    image_scale: float,
    scale: float,
    full_size: tuple[int, int] = (IMAGE_WIDTH, IMAGE_HEIGHT),
) -> CameraModel:
    """``camera`` (written at ``image_scale`` of its full resolution ``full_size`` ``(width,
    height)``: nuScenes' 1600 x 900, or the rig's) for images at ``scale`` of it."""
    k = camera.K.copy()
    k[:2] *= scale / image_scale
    width, height = round(full_size[0] * scale), round(full_size[1] * scale)
    return CameraModel(camera.name, camera.translation, camera.rotation_wxyz, k, width, height)


def lidar_calibration(rig: RigCalibration | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``LIDAR_TOP`` translation ``(3,)`` and rotation ``(4,)`` (w, x, y, z), sensor to ego.

    The dataset's ``LIDAR_TOP`` is its BEV frame (``maptr_ros.data.nuscenes``): nuScenes'
    mounting, or with a rig the rig's BEV frame (``base_link``'s grid unless its file says
    otherwise), so that a model trained on the data predicts in the rig's frame.
    """
    bev = NUSCENES_LIDAR if rig is None else rig.bev
    return np.asarray(bev.translation), np.asarray(bev.rotation_wxyz)
