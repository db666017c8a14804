"""``SampleRecord``: one key-frame sample of a nuScenes-format dataset, as the reader
(``maptr_ros.data.nuscenes``) builds it and the records cache (``maptr_ros.data.records_cache``)
stores it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class SampleRecord:
    """One key-frame sample, everything the dataset and the ground truth need.

    Attributes:
        sample_token: the nuScenes sample token.
        scene_name: name of the sample's scene.
        location: map location (the map expansion file's name).
        timestamp: LiDAR key-frame timestamp, microseconds.
        camera_names: the cameras, in ``maptr_ros.camera.nuscenes_rig.CAMERA_NAMES`` order.
        image_paths: absolute image paths, one per camera.
        image_sizes: ``(width, height)`` per camera, pixels.
        intrinsics: ``(N_cam, 3, 3)`` camera matrices of the full-resolution images.
        T_camera_from_bev: ``(N_cam, 4, 4)`` BEV (LiDAR) frame to each camera's optical frame.
        T_global_from_bev: ``(4, 4)`` LiDAR pose in the global map frame.
        T_global_from_ego: ``(4, 4)`` ego (``base_link``) pose at the LiDAR timestamp.
        T_ego_from_bev: ``(4, 4)`` LiDAR mounting on the ego vehicle (``T_base_from_bev``).
        ego_rotation_wxyz: ``(4,)`` the ego pose's quaternion as the dataset stores it (its
            sign is part of the reference's ``can_bus`` input).
        lidar_path: absolute path of the key frame's ``LIDAR_TOP`` sweep (``.pcd.bin``; its
            points are in the LiDAR frame, which is the BEV frame).
    """

    sample_token: str
    scene_name: str
    location: str
    timestamp: int
    camera_names: tuple[str, ...]
    image_paths: tuple[str, ...]
    image_sizes: tuple[tuple[int, int], ...]
    intrinsics: np.ndarray
    T_camera_from_bev: np.ndarray
    T_global_from_bev: np.ndarray
    T_global_from_ego: np.ndarray
    T_ego_from_bev: np.ndarray
    ego_rotation_wxyz: np.ndarray
    lidar_path: str
