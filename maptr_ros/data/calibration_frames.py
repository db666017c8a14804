"""Camera images that calibrate the int8 backbone's activation ranges: key frames of one
synthetic drive, rendered in memory by ``maptr_ros.data.synth`` (roads, markings, sky,
buildings, vehicles: the statistics of camera data, not of noise).

The same seed gives the same images, so an int8 path is the same network on every run.
``RENDERED_FRAMES`` is what the applications hand to the ``Predictor``
(``maptr_ros.runtime``), which does not import the renderer itself.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from maptr_ros.camera.preprocess import CameraView, camera_set_inputs
from maptr_ros.data.synth.camera_renderer import SceneRenderer
from maptr_ros.data.synth.config import SynthConfig
from maptr_ros.data.synth.lighting import scene_lighting
from maptr_ros.data.synth.writer import plan_scene
from maptr_ros.errors import MaptrError
from maptr_ros.model.config import MapTRConfig

#: Width of the full-size nuScenes camera image the synthetic rig models.
FULL_WIDTH = 1600


class CalibrationFramesError(MaptrError, ValueError):
    """Calibration frames that cannot be rendered (a camera the synthetic rig lacks)."""


def render_calibration_images(
    camera_names: Sequence[str], width: int, count: int, seed: int
) -> list[list[np.ndarray]]:
    """``count`` key frames spread over one synthetic drive.

    Args:
        camera_names: cameras in network order. A camera the synthetic nuScenes rig lacks
            (a model of another rig) gets the images of its cameras in turn: activation
            ranges are statistics of camera images, not of one mounting.
        width: rendered image width in pixels (height follows the 16:9 rig).
        count: frames.
        seed: scene seed.

    Returns:
        Per frame, per camera an RGB ``(H, W, 3)`` uint8 image.

    Raises:
        CalibrationFramesError: ``count < 1``.
    """
    if count < 1:
        msg = f"count must be at least 1, got {count}"
        raise CalibrationFramesError(msg)
    scale = width / FULL_WIDTH
    plan = plan_scene(SynthConfig(seed=seed, image_scale=scale), 0)
    rendered = list(plan.cameras)
    sources = [
        name if name in plan.cameras else rendered[i % len(rendered)]
        for i, name in enumerate(camera_names)
    ]
    renderer = SceneRenderer(
        plan.world, plan.cameras, scene_lighting(plan.rng, plan.night), plan.rng, scale
    )
    picks = np.linspace(0, len(plan.poses) - 1, count).round().astype(int)
    frames = []
    for k in picks:
        images = renderer.render(plan.poses[int(k)])
        frames.append([images[name] for name in sources])
    return frames


class RenderedCalibrationFrames:
    """Rendered synthetic frames as network inputs: a ``CalibrationFrames`` source
    (``maptr_ros.runtime.int8_calibration``)."""

    kind = "rendered frames"

    def __call__(self, config: MapTRConfig, count: int, seed: int) -> list[torch.Tensor]:
        """Network input images ``(N_cam, 3, H, W)`` of ``count`` rendered frames, prepared
        as the ``Predictor`` prepares camera images (fitted, normalised, padded)."""
        frames = []
        width = config.input_size[1]
        for images in render_calibration_images(config.camera_names, width, count, seed):
            views = {
                name: CameraView(image, np.eye(3), np.eye(4))
                for name, image in zip(config.camera_names, images, strict=True)
            }
            batch, _, _ = camera_set_inputs(
                views,
                config.camera_names,
                config.input_size,
                config.pixel_mean,
                config.pixel_std,
                config.resize_filter,
            )
            frames.append(torch.from_numpy(batch))
        return frames

    def digest(self) -> str:
        """SHA-256 of the sources the frames depend on (renderer and preprocessing): part of
        the calibration cache's key."""
        package = Path(__file__).resolve().parents[1]
        digest = hashlib.sha256()
        for path in (package / "data" / "synth", package / "camera" / "preprocess.py"):
            files = sorted(path.rglob("*.py")) if path.is_dir() else [path]
            for file in files:
                digest.update(file.read_bytes())
        digest.update(Path(__file__).read_bytes())
        return digest.hexdigest()


#: The frames every application calibrates its int8 path on.
RENDERED_FRAMES = RenderedCalibrationFrames()
