"""The int8 backbone's calibration: activation observers fitted on camera frames, cached.

The frames come from a ``CalibrationFrames`` source that the caller passes in (the
applications pass ``maptr_ros.data.calibration_frames.RENDERED_FRAMES``, key frames of one
synthetic drive), so the runtime does not depend on the renderer. The same source and seed
give the same images, so an int8 path is the same network on every run.
Producing the frames and running them through the observed network costs several seconds
(about 5 s of a 10 s int8 start-up on a loaded 2-core EPYC), so ``int8_observers`` keeps
the result, the activation observers' state, in a cache folder (``cache_dir``: plain
tensors, read back with ``weights_only=True``) under a key of everything it depends on:
the checkpoint file's SHA-256, the cameras, input size, frame count and seed, the CPU's
int8 dot-product support, the torch version, the frame source's digest and the source of
the quantisation. The next start with the same model converts from the cache. A cache that
cannot be read or written is said in ``Int8Calibration.source`` and calibration runs.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import torch

from maptr_ros.model.config import MapTRConfig
from maptr_ros.model.maptr import MapTR
from maptr_ros.runtime.cpu_features import CpuFeatures
from maptr_ros.runtime.quantize import observe_activations

#: Default seed of the calibration scene (any scene works; fixed for repeatability).
CALIBRATION_SEED = 20260101


class CalibrationFrames(Protocol):
    """A source of calibration images for the int8 path."""

    #: What the frames are, for the calibration's report (``rendered frames``).
    kind: str

    def __call__(self, config: MapTRConfig, count: int, seed: int) -> list[torch.Tensor]:
        """``count`` network input images ``(N_cam, 3, H, W)``, prepared as the
        ``Predictor`` prepares camera images (fitted, normalised, padded)."""
        ...

    def digest(self) -> str:
        """A digest of everything the frames depend on (for the cache key)."""
        ...


def cache_dir() -> Path:
    """``$MAPTR_ROS_CACHE``, else ``$XDG_CACHE_HOME/maptr_ros``, else ``~/.cache/maptr_ros``."""
    if os.environ.get("MAPTR_ROS_CACHE"):
        return Path(os.environ["MAPTR_ROS_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "maptr_ros"


def _source_digest() -> str:
    here = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for name in ("int8_calibration.py", "quantize.py"):
        digest.update((here / name).read_bytes())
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
    frames: CalibrationFrames,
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
        "frames": frames.digest(),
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
    observers = observe_activations(network, frames(config, count, seed), features)
    source = f"calibrated on {count} {frames.kind} in {time.perf_counter() - start:.1f} s"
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
