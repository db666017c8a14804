"""Settings of the synthetic nuScenes-format generator."""

from __future__ import annotations

from dataclasses import dataclass

from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES, IMAGE_WIDTH
from maptr_ros.camera.rig_calibration import RigCalibration

#: The four nuScenes map locations; every one gets a map expansion file.
LOCATIONS: tuple[str, ...] = (
    "boston-seaport",
    "singapore-onenorth",
    "singapore-hollandvillage",
    "singapore-queenstown",
)


def drives_on_left(location: str) -> bool:
    """True where traffic keeps left (the Singapore locations)."""
    return location.startswith("singapore")


@dataclass(frozen=True)
class SynthConfig:
    """What to generate.

    Attributes:
        scenes: number of scenes (one log and one scene each).
        seed: master seed; scene ``i`` draws from ``numpy.random.default_rng([seed, i])``.
        val_scenes: how many of the scenes go to the ``val`` split (the last ones).
        image_scale: written images are ``1600 * scale`` x ``900 * scale`` (with a rig: its
            cameras' resolution times ``scale``); intrinsics follow.
        render_scale: render at this scale (of 1600 x 900, or of the rig's resolution) and
            area-average to ``image_scale`` before the JPEG: what a camera of the written size
            shows of the full-detail world (the renderer's textures, noise and edges at its
            own scale, averaged). None: render at ``image_scale`` (coarser textures below
            1.0: ``texture.GroundPainter``).
        version: the table folder name (``<out>/<version>/*.json``).
        scene_seconds: duration of each scene.
        keyframe_hz: sample rate (nuScenes key frames: 2 Hz).
        jpeg_quality: JPEG quality of the camera images.
        night_fraction: share of scenes rendered in low light.
        lidar_azimuths: ``LIDAR_TOP`` firings per turn of each of its 32 beams
            (``maptr_ros.data.synth.lidar``); about 28k points, 0.55 MB per key frame at 1024.
        rig: the cameras to render (``maptr-synth --rig``, ``load_rig``): their names are the
            dataset's camera channels, their mountings, intrinsics and resolution those of
            the images; the rig's BEV frame is the dataset's ``LIDAR_TOP``. None: nuScenes'.
    """

    scenes: int = 1
    seed: int = 0
    val_scenes: int = 0
    image_scale: float = 1.0
    render_scale: float | None = None
    version: str = "v1.0-synth"
    scene_seconds: float = 20.0
    keyframe_hz: float = 2.0
    jpeg_quality: int = 88
    night_fraction: float = 0.15
    lidar_azimuths: int = 1024
    rig: RigCalibration | None = None

    @property
    def camera_names(self) -> tuple[str, ...]:
        """The dataset's camera channels, in order."""
        return CAMERA_NAMES if self.rig is None else self.rig.camera_names

    def texture_scale(self, scale: float) -> float:
        """For images rendered at ``scale`` of the cameras' resolution: the widest image's
        width over nuScenes' 1600 pixels, how fine the renderer paints textures and whether
        it blurs (``scale`` itself for the nuScenes rig)."""
        if self.rig is None:
            return scale
        widest = max(cam.width for cam in self.rig.cameras.values())
        return scale * widest / IMAGE_WIDTH

    @property
    def samples_per_scene(self) -> int:
        """Key frames per scene."""
        return max(1, round(self.scene_seconds * self.keyframe_hz))
