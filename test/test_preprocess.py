"""The network's camera preprocessing: resizing, normalisation, padding and the one lidar2img
rule."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from maptr_ros.camera.nuscenes_rig import NUSCENES_CAMERAS, NUSCENES_LIDAR, T_camera_from_bev
from maptr_ros.camera.preprocess import (
    PIXEL_MEAN,
    PIXEL_STD,
    CameraView,
    camera_set_inputs,
    lidar2img_matrix,
    normalize_image,
    normalized_batch,
    pad_images,
    resize_image,
)
from maptr_ros.model.config import MapTRConfig, get_config
from maptr_ros.model.from_checkpoint import checkpoint_config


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


def _reference_inputs(image: np.ndarray, scale: float, input_size: tuple[int, int]):
    """The reference's order: normalise the float image, resize it bilinearly, pad."""
    normed = (image.astype(np.float32) - np.float32(PIXEL_MEAN)) / np.float32(PIXEL_STD)
    h, w = image.shape[:2]
    size = (int(w * scale), int(h * scale))
    resized = cv2.resize(normed, size, interpolation=cv2.INTER_LINEAR).transpose(2, 0, 1)
    out = np.zeros((3, *input_size), dtype=np.float32)
    out[:, : size[1], : size[0]] = resized
    return out


@pytest.mark.parametrize(("name", "tolerance"), [("nano", 1e-5), ("tiny", 0.5 / min(PIXEL_STD))])
def test_reference_configs_resize_as_the_reference(name: str, tolerance: float) -> None:
    config = get_config(name)
    assert config.resize_filter == "bilinear"
    image = np.random.default_rng(1).integers(0, 256, (900, 1600, 3), dtype=np.uint8)
    view = CameraView(image, np.eye(3), np.eye(4))
    images, _, _ = camera_set_inputs(
        {"CAM_FRONT": view}, ["CAM_FRONT"], config.input_size, resize_filter="bilinear"
    )
    expected = _reference_inputs(image, config.image_scale, config.input_size)
    # nano's 1/5: every bilinear tap lands on a pixel (exact); tiny's 1/2: between two, so
    # resizing uint8 before normalising rounds to half a grey level.
    np.testing.assert_allclose(images[0], expected, rtol=0, atol=tolerance + 1e-5)
    if name == "nano":  # at 1/2 both filters average 2 x 2 pixels; at 1/5 they differ
        area, _, _ = camera_set_inputs(
            {"CAM_FRONT": view}, ["CAM_FRONT"], config.input_size, resize_filter="area"
        )
        assert np.abs(area[0] - expected).max() > 0.5


def test_area_filter_for_small_and_for_checkpoints_from_before_the_field() -> None:
    assert get_config("small").resize_filter == "area"
    older = {k: v for k, v in dataclasses.asdict(get_config("nano")).items()}
    del older["resize_filter"]
    assert MapTRConfig.from_dict(older).resize_filter == "area"
    with pytest.raises(ValueError, match="resize_filter"):
        get_config("nano").replace(resize_filter="cubic")
    with pytest.raises(ValueError, match="resize_filter"):
        resize_image(np.zeros((4, 4, 3), np.uint8), (2, 2), "cubic")


def test_official_conversions_from_before_the_field_resize_bilinearly() -> None:
    older = dataclasses.asdict(get_config("nano"))
    del older["resize_filter"]
    converted = {"config": older, "origin": {"official": "maptr_nano_r18_110e"}}
    assert checkpoint_config(converted, "nano.pt").resize_filter == "bilinear"
    assert checkpoint_config({"config": older}, "ours.pt").resize_filter == "area"


def test_area_filter_halves_first_and_stays_close_to_one_area_step() -> None:
    rng = np.random.default_rng(2)
    yy, xx = np.mgrid[0:900, 0:1600]
    ramps = np.stack([xx * 0.15, yy * 0.25, (xx + yy) * 0.1], -1)
    image = np.clip(ramps + rng.normal(0.0, 20.0, ramps.shape), 0, 255).astype(np.uint8)

    def one_area_step(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        return cv2.resize(img, size, interpolation=cv2.INTER_AREA)

    # 8.33x: halvings to 400 x 225, then one area step (measured 0.89 grey levels here)
    ours = resize_image(image, (192, 108), "area").astype(int)
    assert np.abs(ours - one_area_step(image, (192, 108))).mean() < 1.5
    for size in ((320, 180), (400, 225)):  # whole ratios: one area step, a box filter
        expected = one_area_step(image, size)
        np.testing.assert_array_equal(resize_image(image, size, "area"), expected)
    halved = resize_image(image, (800, 450), "area")  # an exact halving: 2 x 2 means
    means = image.reshape(450, 2, 800, 2, 3).astype(float).mean(axis=(1, 3))
    assert np.abs(halved - means).max() <= 0.5 + 1e-9
    crop = image[:180, :320]  # under 2x: one area step
    np.testing.assert_array_equal(
        resize_image(crop, (192, 108), "area"), one_area_step(crop, (192, 108))
    )
