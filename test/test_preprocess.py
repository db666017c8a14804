"""The network's camera preprocessing: normalisation, padding and the one lidar2img rule."""

from __future__ import annotations

import numpy as np
import pytest

from maptr_ros.model.preprocess import (
    PIXEL_MEAN,
    PIXEL_STD,
    lidar2img_matrix,
    normalize_image,
    normalized_batch,
    pad_images,
)
from maptr_ros.nuscenes_rig import NUSCENES_CAMERAS, NUSCENES_LIDAR, T_camera_from_bev


def test_pad_normalize_and_projection_helpers() -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (20, 30, 3)).astype(np.uint8)
    naive = ((rgb - np.array(PIXEL_MEAN)) / np.array(PIXEL_STD)).transpose(2, 0, 1)
    np.testing.assert_allclose(normalize_image(rgb), naive, rtol=1e-5, atol=1e-5)
    batch = normalized_batch([rgb, None], 32)
    assert batch.shape == (2, 3, 32, 32)
    np.testing.assert_allclose(batch[0, :, :20, :30], naive, rtol=1e-5, atol=1e-5)
    assert not batch[0, :, 20:].any() and not batch[1].any()
    imgs = [np.ones((3, 180, 320), np.float32), np.ones((3, 100, 330), np.float32)]
    out = pad_images(imgs, 32)
    assert out.shape == (2, 3, 192, 352)
    assert out[1, :, 100:].sum() == 0 and out[1, :, :100, :330].min() == 1
    k = np.array([[1000.0, 0, 800], [0, 1000.0, 450], [0, 0, 1]])
    p = lidar2img_matrix(k, np.eye(4), (1600, 900), (320, 180))
    np.testing.assert_allclose(p[:2, :3], 0.2 * k[:2])


def test_lidar2img_scales_pixels_with_the_image_from_its_corner() -> None:
    camera = NUSCENES_CAMERAS["CAM_FRONT"]
    T = T_camera_from_bev(camera, NUSCENES_LIDAR)
    k = camera.camera_matrix
    full = lidar2img_matrix(k, T)
    np.testing.assert_allclose(full, lidar2img_matrix(k, T, (1600, 900), (1600, 900)))
    scaled = lidar2img_matrix(k, T, (1600, 900), (320, 180))
    point = np.array([1.0, 12.0, -1.8, 1.0])
    u_full, v_full, d_full = full[:3] @ point
    u, v, d = scaled[:3] @ point
    assert d == pytest.approx(d_full)
    assert (u / d, v / d) == pytest.approx((0.2 * u_full / d_full, 0.2 * v_full / d_full))
    per_axis = lidar2img_matrix(k, T, (1600, 900), (400, 300))
    np.testing.assert_allclose(per_axis[:2], np.diag([0.25, 1 / 3]) @ full[:2])


def test_lidar2img_wants_both_sizes_or_neither() -> None:
    with pytest.raises(ValueError, match="both camera_size and image_size"):
        lidar2img_matrix(np.eye(3), np.eye(4), (1600, 900))
