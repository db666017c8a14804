"""Example network inputs: random images with the nuScenes rig's projections, for tracing,
export and benchmarks."""

from __future__ import annotations

import numpy as np
import torch

from maptr_ros.camera.nuscenes_rig import (
    CAMERA_NAMES,
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    NUSCENES_CAMERAS,
    NUSCENES_LIDAR,
    T_camera_from_bev,
)
from maptr_ros.camera.preprocess import lidar2img_matrix
from maptr_ros.model.config import MapTRConfig


def example_inputs(
    config: MapTRConfig, batch: int = 1, device: str | torch.device = "cpu"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Random images and the nuScenes rig's ``lidar2img`` for a config, on ``device`` (a
    camera of another rig takes the nuScenes camera of its index, in turn: example inputs
    only need plausible projections)."""
    cameras = [
        NUSCENES_CAMERAS.get(name, NUSCENES_CAMERAS[CAMERA_NAMES[i % len(CAMERA_NAMES)]])
        for i, name in enumerate(config.camera_names)
    ]
    mats = [
        lidar2img_matrix(
            camera.camera_matrix,
            T_camera_from_bev(camera, NUSCENES_LIDAR),
            (IMAGE_WIDTH, IMAGE_HEIGHT),
            config.image_size,
        )
        for camera in cameras
    ]
    lidar2img = torch.tensor(np.stack(mats), dtype=torch.float32)[None].repeat(batch, 1, 1, 1)
    images = torch.randn(batch, config.num_cameras, 3, *config.input_size)
    return images.to(device), lidar2img.to(device)
