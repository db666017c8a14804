"""Camera images that calibrate the int8 backbone's activation ranges: key frames of one
synthetic drive, rendered in memory by ``maptr_ros.data.synth`` (roads, markings, sky,
buildings, vehicles: the statistics of camera data, not of noise).

The same seed gives the same images, so an int8 path is the same network on every run.
Rendering the frames and running them through the observed network costs several seconds
(about 5 s of a 10 s int8 start-up on a loaded 2-core EPYC), so ``int8_observers`` keeps
the result, the activation observers' state, in a cache folder (``cache_dir``: plain
tensors, read back with ``weights_only=True``) under a key of everything it depends on:
the checkpoint file's SHA-256, the cameras, input size, frame count and seed, the CPU's
int8 dot-product support, the torch version and the source of the renderer and of the
quantisation. The next start with the same model converts from the cache. A cache that
cannot be read or written is said in ``Int8Calibration.source`` and calibration runs.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from maptr_ros.cpu_features import CpuFeatures
from maptr_ros.data.synth.camera_renderer import SceneRenderer
from maptr_ros.data.synth.config import SynthConfig
from maptr_ros.data.synth.lighting import scene_lighting
from maptr_ros.data.synth.writer import plan_scene
from maptr_ros.model.config import MapTRConfig
from maptr_ros.model.maptr import MapTR
from maptr_ros.model.preprocess import CameraView, camera_set_inputs
from maptr_ros.model.quantize import observe_activations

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


def calibration_frames(
    config: MapTRConfig, count: int = 4, seed: int = CALIBRATION_SEED
) -> list[torch.Tensor]:
    """Network input images ``(N_cam, 3, H, W)`` of ``count`` rendered frames, prepared as the
    ``Predictor`` prepares camera images (fitted, normalised, padded)."""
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


def cache_dir() -> Path:
    """``$MAPTR_ROS_CACHE``, else ``$XDG_CACHE_HOME/maptr_ros``, else ``~/.cache/maptr_ros``."""
    if os.environ.get("MAPTR_ROS_CACHE"):
        return Path(os.environ["MAPTR_ROS_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "maptr_ros"


#: Sources whose change changes the calibration (the renderer, its inputs, the quantisation).
_SOURCES = ("data/synth", "int8_calibration.py", "model/quantize.py", "model/preprocess.py")


def _source_digest() -> str:
    package = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for name in _SOURCES:
        path = package / name
        for file in sorted(path.rglob("*.py")) if path.is_dir() else [path]:
            digest.update(file.read_bytes())
    return digest.hexdigest()


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes, hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@dataclass(frozen=True)
class Int8Calibration:
    """The int8 path's calibration and where it came from (``source``, for the log)."""

    observers: dict[str, torch.Tensor]
    source: str


def int8_observers(
    network: MapTR,
    checkpoint_sha256: str,
    features: CpuFeatures,
    count: int = 4,
    seed: int = CALIBRATION_SEED,
    use_cache: bool = True,
) -> Int8Calibration:
    """The activation observers of ``network``'s int8 backbone and neck, from the cache when
    it holds them for exactly this model and setting, else calibrated (and cached)."""
    config = network.config
    key_fields = {
        "checkpoint_sha256": checkpoint_sha256,
        "cameras": list(config.camera_names),
        "input_size": list(config.input_size),
        "count": count,
        "seed": seed,
        "int8_dot": features.int8_dot,
        "torch": torch.__version__,
        "sources": _source_digest(),
    }
    key = json.dumps(key_fields, sort_keys=True)
    path = cache_dir() / "int8" / f"{hashlib.sha256(key.encode()).hexdigest()[:32]}.pt"
    problem = ""
    if use_cache and path.is_file():
        try:
            stored = torch.load(path, map_location="cpu", weights_only=True)
            if stored.get("key") == key:
                return Int8Calibration(dict(stored["observers"]), f"cached in {path}")
            problem = f"; {path} was for another key"
        except Exception as exc:  # a damaged cache file is recalibrated, not fatal
            problem = f"; unreadable cache {path} ({type(exc).__name__}: {exc})"
    start = time.perf_counter()
    observers = observe_activations(network, calibration_frames(config, count, seed), features)
    source = f"calibrated on {count} rendered frames in {time.perf_counter() - start:.1f} s"
    if use_cache:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            partial = path.with_suffix(f".{os.getpid()}.tmp")
            torch.save({"key": key, "observers": observers}, partial)
            partial.replace(path)  # atomic: a concurrent reader sees all or nothing
            source += f", cached in {path}"
        except OSError as exc:
            source += f" (not cached: {exc})"
    return Int8Calibration(observers, source + problem)
