"""Camera message decoding and validation (message objects, no ROS graph needed)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from maptr_ros.ros.images import (
    InvalidMessageError,
    compressed_image_to_rgb,
    intrinsics_from_camera_info,
    raw_image_to_rgb,
)


def rgb_pattern(h: int = 36, w: int = 64) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 255, (h, w, 3), dtype=np.uint8)


def raw(image: np.ndarray, encoding: str, pad: int = 0) -> Image:
    h, w = image.shape[:2]
    rows = image.reshape(h, -1)
    if pad:
        rows = np.concatenate([rows, np.full((h, pad), 7, np.uint8)], axis=1)
    return Image(height=h, width=w, encoding=encoding, step=rows.shape[1], data=rows.tobytes())


@pytest.mark.parametrize("pad", [0, 13])
def test_raw_encodings_decode_to_rgb(pad: int) -> None:
    rgb = rgb_pattern()
    np.testing.assert_array_equal(raw_image_to_rgb(raw(rgb, "rgb8", pad)), rgb)
    np.testing.assert_array_equal(raw_image_to_rgb(raw(rgb[..., ::-1].copy(), "bgr8", pad)), rgb)
    mono = rgb[..., 0].copy()
    out = raw_image_to_rgb(raw(mono[..., None], "mono8", pad))
    np.testing.assert_array_equal(out, np.repeat(mono[..., None], 3, axis=2))


def test_bad_raw_images_name_the_problem() -> None:
    rgb = rgb_pattern()
    bad_encoding = raw(rgb, "yuv422")
    with pytest.raises(InvalidMessageError, match="unsupported encoding") as info:
        raw_image_to_rgb(bad_encoding)
    assert info.value.kind == "bad_encoding"
    short_step = raw(rgb, "rgb8")
    short_step.step = 10
    with pytest.raises(InvalidMessageError, match="step") as info:
        raw_image_to_rgb(short_step)
    assert info.value.kind == "bad_size"
    wrong_height = raw(rgb, "rgb8")
    wrong_height.height = 40
    with pytest.raises(InvalidMessageError, match="bytes") as info:
        raw_image_to_rgb(wrong_height)
    assert info.value.kind == "bad_size"


def test_jpeg_decodes_and_reduced_decoding_matches_a_resize() -> None:
    smooth = cv2.GaussianBlur(rgb_pattern(360, 640), (0, 0), 8)
    ok, jpeg = cv2.imencode(".jpg", smooth[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    msg = CompressedImage(format="jpeg", data=jpeg.tobytes())
    full = compressed_image_to_rgb(msg)
    assert full.shape == (360, 640, 3)
    assert np.abs(full.astype(int) - smooth).mean() < 3
    quarter = compressed_image_to_rgb(msg, reduction=4)
    assert quarter.shape == (90, 160, 3)
    resized = cv2.resize(full, (160, 90), interpolation=cv2.INTER_AREA)
    assert np.abs(quarter.astype(int) - resized).mean() < 3


def test_corrupt_jpeg_is_rejected() -> None:
    _, jpeg = cv2.imencode(".jpg", rgb_pattern())
    truncated = CompressedImage(format="jpeg", data=jpeg.tobytes()[:40])
    with pytest.raises(InvalidMessageError) as info:
        compressed_image_to_rgb(truncated)
    assert info.value.kind == "corrupt_image"
    with pytest.raises(InvalidMessageError):
        compressed_image_to_rgb(CompressedImage(format="jpeg", data=b""))


def test_camera_info_validation() -> None:
    info = CameraInfo(width=1600, height=900)
    info.k = [1266.0, 0.0, 816.0, 0.0, 1266.0, 491.0, 0.0, 0.0, 1.0]
    k, w, h = intrinsics_from_camera_info(info)
    assert (w, h) == (1600, 900) and k[0, 2] == 816.0
    for bad in ([0.0] * 9, [float("nan")] + [1.0] * 8):
        info.k = bad
        with pytest.raises(InvalidMessageError) as err:
            intrinsics_from_camera_info(info)
        assert err.value.kind == "bad_camera_info"
