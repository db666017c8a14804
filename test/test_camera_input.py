"""Camera messages into frames and sets (``maptr_ros.ros.camera_input``), without a ROS graph:
the same camera sent raw or compressed reaches the network with the same projection."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from maptr_ros.camera.nuscenes_rig import NUSCENES_CAMERAS, NUSCENES_LIDAR, T_camera_from_bev
from maptr_ros.camera.preprocess import CameraView, camera_set_inputs
from maptr_ros.camera.rig_calibration import nuscenes_rig
from maptr_ros.model.config import get_config
from maptr_ros.ros.camera_input import CameraInput, CameraMessages
from maptr_ros.ros.camera_sync import CameraSynchronizer
from maptr_ros.ros.images import InvalidMessageError

CAMERA = "CAM_FRONT"


def camera_picture(width: int = 1600, height: int = 900) -> np.ndarray:
    """A smooth RGB picture, like a camera's (JPEG keeps it close)."""
    yy, xx = np.mgrid[0:height, 0:width]
    return np.stack([xx * 0.15, yy * 0.25, (xx + yy) * 0.1], -1).astype(np.uint8)


def camera_info(width: int = 1600, height: int = 900) -> CameraInfo:
    k = NUSCENES_CAMERAS[CAMERA].camera_matrix * [[width / 1600], [height / 900], [1.0]]
    return CameraInfo(width=width, height=height, k=k.reshape(-1).tolist())


def raw_message(rgb: np.ndarray) -> Image:
    h, w = rgb.shape[:2]
    return Image(height=h, width=w, encoding="rgb8", step=3 * w, data=rgb.tobytes())


def jpeg_message(rgb: np.ndarray) -> CompressedImage:
    ok, data = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]))
    assert ok
    return CompressedImage(format="jpeg", data=data.tobytes())


def network_lidar2img(camera_input: CameraInput, msg: Image | CompressedImage, config) -> tuple:
    """The decoded image's size and the lidar2img the network gets for the message."""
    input_type = "compressed" if isinstance(msg, CompressedImage) else "raw"
    frame = camera_input.frame(CAMERA, msg, 0, input_type)
    T = T_camera_from_bev(NUSCENES_CAMERAS[CAMERA], NUSCENES_LIDAR)
    view = CameraView(frame.image, frame.intrinsics, T, frame.camera_size)
    _, lidar2img, mask = camera_set_inputs({CAMERA: view}, config.camera_names, config.input_size)
    assert mask.tolist() == [name == CAMERA for name in config.camera_names]
    return frame.image.shape[:2], lidar2img[config.camera_names.index(CAMERA)]


@pytest.mark.parametrize(("config_name", "reduction"), [("nano", 1), ("small", 4), ("tiny", 2)])
def test_the_same_camera_raw_and_compressed_gets_the_same_lidar2img(
    config_name: str, reduction: int
) -> None:
    config = get_config(config_name)
    camera_input = CameraInput(nuscenes_rig(), config.input_size, config.resize_filter)
    camera_input.on_camera_info(CAMERA, camera_info())
    rgb = camera_picture()
    raw_size, raw_l2i = network_lidar2img(camera_input, raw_message(rgb), config)
    jpeg_size, jpeg_l2i = network_lidar2img(camera_input, jpeg_message(rgb), config)
    assert raw_size == (900, 1600)
    # The JPEG is decoded at the reduction the resize chain allows (nano's bilinear 1/5:
    # none; small's area 1/8.33: its two halvings; tiny's bilinear 1/2: one) ...
    assert jpeg_size == (-(-900 // reduction), 1600 // reduction)
    # ... and still projects exactly as the full image: principal points included.
    np.testing.assert_array_equal(jpeg_l2i, raw_l2i)
    scale = config.image_size[0] / 1600
    k = NUSCENES_CAMERAS[CAMERA].camera_matrix
    point = np.linalg.inv(T_camera_from_bev(NUSCENES_CAMERAS[CAMERA], NUSCENES_LIDAR)) @ [
        0.0, 0.0, 10.0, 1.0,
    ]  # fmt: skip
    u, v, d = raw_l2i[:3] @ point  # a point on the optical axis: the principal point
    assert (u / d, v / d) == pytest.approx((scale * k[0, 2], scale * k[1, 2]), abs=1e-3)


def test_a_frame_keeps_its_calibrated_intrinsics_and_size() -> None:
    camera_input = CameraInput(nuscenes_rig(), get_config("small").input_size)
    camera_input.on_camera_info(CAMERA, camera_info(800, 450))
    frame = camera_input.frame(CAMERA, jpeg_message(camera_picture(800, 450)), 7, "compressed")
    assert frame.image.shape == (225, 400, 3)  # decoded at half size for a 192x108 input
    assert frame.camera_size == (800, 450) and frame.received_ns == 7
    np.testing.assert_allclose(frame.intrinsics, np.asarray(camera_info(800, 450).k).reshape(3, 3))
    with pytest.raises(InvalidMessageError, match="aspect") as info:
        camera_input.frame(CAMERA, raw_message(camera_picture(800, 600)), 0)
    assert info.value.kind == "bad_size"


def test_camera_messages_form_a_set_from_info_and_images() -> None:
    cameras = ("CAM_FRONT", "CAM_BACK")
    sync = CameraSynchronizer(list(cameras), slop_s=0.06, timeout_s=10.0, max_skew_s=2.0)
    messages = CameraMessages(CameraInput(nuscenes_rig(), (192, 320)), sync)
    rgb = camera_picture(320, 180)
    sets = []
    for i, camera in enumerate(cameras):
        assert messages.on_message(camera, "info", camera_info(320, 180), 0) is None
        msg = raw_message(rgb)
        msg.header.stamp.sec = 5
        msg.header.frame_id = camera
        sets.append(messages.on_message(camera, "image", msg, 1_000 + i))
    assert sets[0] is None
    assert sets[1] is not None and sets[1].cameras == cameras
    assert {f.camera_size for f in sets[1].frames} == {(320, 180)}


def test_the_input_type_picks_the_decoder_not_the_message():
    camera_input = CameraInput(nuscenes_rig(), (192, 320))
    camera_input.on_camera_info(CAMERA, camera_info(320, 180))
    jpeg = jpeg_message(camera_picture(320, 180))
    assert camera_input.frame(CAMERA, jpeg, 0, "compressed").image.shape == (180, 320, 3)
    raw = raw_message(camera_picture(320, 180))
    assert camera_input.frame(CAMERA, raw, 0, "raw").image.shape == (180, 320, 3)
    with pytest.raises(ValueError, match="input_type must be one of raw, compressed"):
        camera_input.frame(CAMERA, raw, 0, "png")
