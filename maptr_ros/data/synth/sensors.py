"""The synthetic rig: the nuScenes cameras and LiDAR with a small per-scene calibration jitter."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maptr_ros.camera.nuscenes_rig import (
    CAMERA_NAMES,
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    NUSCENES_CAMERAS,
    NUSCENES_LIDAR,
)
from maptr_ros.frames import matrix_to_quaternion, quaternion_to_matrix, transform_from_pose


@dataclass(frozen=True)
class CameraModel:
    """A camera of one scene, for the images as written.

    Attributes:
        name: nuScenes channel name.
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


def scene_cameras(rng: np.random.Generator, image_scale: float) -> dict[str, CameraModel]:
    """The six cameras of a scene: the nuScenes mounting with jitter (1.5 cm, 0.3 deg, 0.5 %)."""
    width, height = round(IMAGE_WIDTH * image_scale), round(IMAGE_HEIGHT * image_scale)
    out = {}
    for name in CAMERA_NAMES:
        cal = NUSCENES_CAMERAS[name]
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


def rescaled_camera(camera: CameraModel, image_scale: float, scale: float) -> CameraModel:
    """``camera`` (written at ``image_scale``) for images at ``scale`` of 1600 x 900."""
    k = camera.K.copy()
    k[:2] *= scale / image_scale
    width, height = round(IMAGE_WIDTH * scale), round(IMAGE_HEIGHT * scale)
    return CameraModel(camera.name, camera.translation, camera.rotation_wxyz, k, width, height)


def lidar_calibration() -> tuple[np.ndarray, np.ndarray]:
    """``LIDAR_TOP`` translation ``(3,)`` and rotation ``(4,)`` (w, x, y, z), sensor to ego."""
    return np.asarray(NUSCENES_LIDAR.translation), np.asarray(NUSCENES_LIDAR.rotation_wxyz)
