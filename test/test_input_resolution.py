"""One synthetic key frame delivered at 1600 x 900, 800 x 450 and 320 x 180 reaches the shipped
network as (nearly) the same input, along the dataset path, the ``Predictor`` and the node's
compressed path (``maptr_ros.camera.preprocess``: ``jpeg_reduction`` and ``resize_image``).

Tolerances, in grey levels (0-255) of the network image before normalisation; the figures
measured on this frame (seed 9101, scene 0, key frame 0, front and back cameras) in brackets:

* Predictor (the decoded JPEG) vs dataset (the file): exactly equal.
* node (the JPEG decoded at ``jpeg_reduction``, then the Predictor) vs dataset: mean
  absolute difference <= 0.5 (0.3), PSNR >= 45 dB (54).
* the same scene from a 800 x 450 or 320 x 180 camera (the full render area-averaged to
  that size, then JPEG-encoded there, as a camera of that resolution delivers) vs from the
  1600 x 900 camera: mean absolute difference <= 2.0 (0.5 and 1.5), PSNR >= 36 dB (49, 40).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, CompressedImage

from maptr_ros.camera.preprocess import (
    PIXEL_STD,
    CameraView,
    jpeg_reduction,
    network_image_size,
    normalized_batch,
    resize_image,
)
from maptr_ros.camera.rig_calibration import nuscenes_rig
from maptr_ros.data.image_cache import ImageCache, read_rgb
from maptr_ros.data.synth.camera_renderer import SceneRenderer
from maptr_ros.data.synth.config import SynthConfig
from maptr_ros.data.synth.lighting import scene_lighting
from maptr_ros.data.synth.writer import plan_scene
from maptr_ros.ros.camera_input import CameraInput
from maptr_ros.runtime.predictor import Predictor, default_checkpoint

CAMERAS = ("CAM_FRONT", "CAM_BACK")
SOURCES = ((1600, 900), (800, 450), (320, 180))
QUALITY = 88  # maptr-synth's


@pytest.fixture(scope="module")
def predictor() -> Predictor:
    return Predictor(default_checkpoint(), device="cpu")


@pytest.fixture(scope="module")
def camera_files(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple, Path]:
    """JPEGs of one key frame per camera and source size (see the module docstring)."""
    plan = plan_scene(SynthConfig(scenes=1, seed=9101, image_scale=1.0), 0)
    light = scene_lighting(plan.rng, plan.night)
    renders = SceneRenderer(plan.world, plan.cameras, light, plan.rng, 1.0).render(plan.poses[0])
    out = tmp_path_factory.mktemp("cameras")
    files = {}
    for cam in CAMERAS:
        for size in SOURCES:
            image = resize_image(renders[cam], size, "area")
            ok, buf = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, QUALITY])
            assert ok
            files[cam, size] = out / f"{cam}_{size[0]}.jpg"
            files[cam, size].write_bytes(buf.tobytes())
    return files


def camera_matrix(cam: str, size: tuple) -> np.ndarray:
    """The nuScenes camera's matrix for images of ``size``."""
    return nuscenes_rig().cameras[cam].camera_matrix * [[size[0] / 1600], [size[1] / 900], [1]]


def grey_levels(network_input: np.ndarray) -> np.ndarray:
    """A normalised ``(3, H, W)`` input back on the 0-255 scale (differences only)."""
    return network_input * np.float32(PIXEL_STD)[:, None, None]


def differences(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    d = grey_levels(a).astype(np.float64) - grey_levels(b)
    mse = max(float(np.mean(d**2)), 1e-12)
    return float(np.abs(d).mean()), float(10 * np.log10(255.0**2 / mse))


def dataset_input(predictor: Predictor, path: Path, size: tuple) -> np.ndarray:
    """The network image ``MapDataset`` makes of the file (cropped to the image)."""
    cfg = predictor.config
    img = ImageCache(enabled=False).load(path, cfg.image_size, size, cfg.resize_filter)
    return normalized_batch([img], 1, cfg.pixel_mean, cfg.pixel_std)[0]


def predictor_input(predictor: Predictor, cam: str, image: np.ndarray, size: tuple) -> np.ndarray:
    views = {cam: CameraView(image, camera_matrix(cam, size), np.eye(4), size)}
    images, _, _ = predictor.preprocess(views)
    w, h = network_image_size(size, predictor.config.input_size)
    return images[0, predictor.camera_names.index(cam), :, :h, :w].numpy()


def node_input(predictor: Predictor, cam: str, path: Path, size: tuple) -> np.ndarray:
    """The node's compressed path: ``CameraInput`` decodes, the Predictor prepares."""
    cfg = predictor.config
    camera_input = CameraInput(nuscenes_rig(), cfg.input_size, cfg.resize_filter)
    k = camera_matrix(cam, size).reshape(-1).tolist()
    camera_input.on_camera_info(cam, CameraInfo(width=size[0], height=size[1], k=k))
    msg = CompressedImage(format="jpeg", data=path.read_bytes())
    frame = camera_input.frame(cam, msg, 0, "compressed")
    return predictor_input(predictor, cam, frame.image, size)


@pytest.mark.parametrize("cam", CAMERAS)
@pytest.mark.parametrize("size", SOURCES)
def test_the_predictor_and_the_node_prepare_a_file_as_the_dataset(
    predictor, camera_files, cam, size
):
    path = camera_files[cam, size]
    dataset = dataset_input(predictor, path, size)
    assert dataset.shape == (3, 108, 192)
    np.testing.assert_array_equal(predictor_input(predictor, cam, read_rgb(path), size), dataset)
    mean_abs, psnr = differences(node_input(predictor, cam, path, size), dataset)
    assert mean_abs <= 0.5 and psnr >= 45.0, (mean_abs, psnr)


def test_the_old_coarser_decode_was_off_the_chain(predictor, camera_files):
    """What the node did before: 1600 x 900 decoded at 1/8 (200 x 113), then resized."""
    path = camera_files["CAM_FRONT", (1600, 900)]
    assert jpeg_reduction((1600, 900), predictor.config.image_size) == 4
    dataset = dataset_input(predictor, path, (1600, 900))
    coarse = predictor_input(predictor, "CAM_FRONT", read_rgb(path, 8), (1600, 900))
    mean_abs, _ = differences(coarse, dataset)
    assert mean_abs > 1.0  # what the tolerance of the node's path above rules out


@pytest.mark.parametrize("cam", CAMERAS)
@pytest.mark.parametrize("size", SOURCES[1:])
def test_one_scene_at_any_source_resolution_gives_the_same_input(
    predictor, camera_files, cam, size
):
    full = dataset_input(predictor, camera_files[cam, (1600, 900)], (1600, 900))
    for route in ("dataset", "node"):
        path = camera_files[cam, size]
        if route == "dataset":
            smaller = dataset_input(predictor, path, size)
        else:
            smaller = node_input(predictor, cam, path, size)
        mean_abs, psnr = differences(smaller, full)
        assert mean_abs <= 2.0 and psnr >= 36.0, (route, mean_abs, psnr)
