"""Camera images that calibrate the int8 backbone's activation ranges: key frames of one
synthetic drive, rendered in memory by ``maptr_ros.data.synth`` (roads, markings, sky,
buildings, vehicles: the statistics of camera data, not of noise).

The same seed gives the same images, so an int8 path is the same network on every run.
Rendering a scene costs about a second plus half a second per frame at 320 x 180 on one
core.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from maptr_ros.data.synth.camera_renderer import SceneRenderer
from maptr_ros.data.synth.config import SynthConfig
from maptr_ros.data.synth.lighting import scene_lighting
from maptr_ros.data.synth.writer import plan_scene

#: Width of the full-size nuScenes camera image the synthetic rig models.
FULL_WIDTH = 1600
#: Default seed of the calibration scene (any scene works; fixed for repeatability).
CALIBRATION_SEED = 20260101


def render_calibration_images(
    camera_names: Sequence[str], width: int, count: int = 4, seed: int = CALIBRATION_SEED
) -> list[list[np.ndarray]]:
    """``count`` key frames spread over one synthetic drive.

    Args:
        camera_names: cameras in network order (nuScenes names).
        width: rendered image width in pixels (height follows the 16:9 rig).
        count: frames.
        seed: scene seed.

    Returns:
        Per frame, per camera an RGB ``(H, W, 3)`` uint8 image.

    Raises:
        ValueError: a camera the synthetic rig does not have, or ``count < 1``.
    """
    if count < 1:
        msg = f"count must be at least 1, got {count}"
        raise ValueError(msg)
    scale = width / FULL_WIDTH
    plan = plan_scene(SynthConfig(seed=seed, image_scale=scale), 0)
    missing = [name for name in camera_names if name not in plan.cameras]
    if missing:
        msg = f"the synthetic rig has no camera {', '.join(missing)}"
        raise ValueError(msg)
    renderer = SceneRenderer(
        plan.world, plan.cameras, scene_lighting(plan.rng, plan.night), plan.rng, scale
    )
    picks = np.linspace(0, len(plan.poses) - 1, count).round().astype(int)
    frames = []
    for k in picks:
        images = renderer.render(plan.poses[int(k)])
        frames.append([images[name] for name in camera_names])
    return frames
