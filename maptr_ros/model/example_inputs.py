"""Example network inputs: random images with the nuScenes rig's projections, for tracing,
export and benchmarks."""

from __future__ import annotations

import numpy as np
import torch

from maptr_ros.camera.nuscenes_rig import (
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
    """Random images and the nuScenes rig's ``lidar2img`` for a config, on ``device``."""
    mats = [
        lidar2img_matrix(
            NUSCENES_CAMERAS[name].camera_matrix,
            T_camera_from_bev(NUSCENES_CAMERAS[name], NUSCENES_LIDAR),
            (IMAGE_WIDTH, IMAGE_HEIGHT),
            config.image_size,
        )
        for name in config.camera_names
    ]
    lidar2img = torch.tensor(np.stack(mats), dtype=torch.float32)[None].repeat(batch, 1, 1, 1)
    images = torch.randn(batch, config.num_cameras, 3, *config.input_size)
    return images.to(device), lidar2img.to(device)
