"""The nuScenes camera rig: public calibration of the n015 logs (1600x900 images).

The synthetic generator builds its rig from these figures and the node uses them as its
default calibration. Values are sensor to ego (``base_link``): translation in metres,
rotation quaternion (w, x, y, z), and pinhole intrinsics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maptr_ros.frames import invert_transform, transform_from_pose

#: The six cameras in nuScenes order; the network's camera dimension follows this order.
CAMERA_NAMES: tuple[str, ...] = (
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_FRONT_LEFT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_BACK_RIGHT",
)
LIDAR_NAME = "LIDAR_TOP"
IMAGE_WIDTH = 1600
IMAGE_HEIGHT = 900


@dataclass(frozen=True)
class SensorCalibration:
    """One sensor's mounting (sensor to ``base_link``) and, for cameras, its intrinsics."""

    name: str
    translation: tuple[float, float, float]
    rotation_wxyz: tuple[float, float, float, float]
    intrinsics: tuple[tuple[float, float, float], ...] | None = None  # (3, 3), pixels
    width: int = IMAGE_WIDTH
    height: int = IMAGE_HEIGHT

    @property
    def T_base_from_sensor(self) -> np.ndarray:
        """4x4 transform from the sensor frame to ``base_link``."""
        return transform_from_pose(self.translation, self.rotation_wxyz)

    @property
    def camera_matrix(self) -> np.ndarray:
        """Intrinsics ``(3, 3)``; raises ValueError for a sensor without them."""
        if self.intrinsics is None:
            msg = f"sensor {self.name} has no intrinsics"
            raise ValueError(msg)
        return np.asarray(self.intrinsics, dtype=np.float64)


def _camera(name: str, t: tuple, q: tuple, f: float, cx: float, cy: float) -> SensorCalibration:
    k = ((f, 0.0, cx), (0.0, f, cy), (0.0, 0.0, 1.0))
    return SensorCalibration(name, t, q, k)


NUSCENES_CAMERAS: dict[str, SensorCalibration] = {
    c.name: c
    for c in (
        _camera(
            "CAM_FRONT",
            (1.70079118954, 0.0159456324149, 1.51095763913),
            (0.4998015430569128, -0.5030316162024876, 0.4997798114386805, -0.49737083824542755),
            1266.417203046554,
            816.2670197447984,
            491.50706579294757,
        ),
        _camera(
            "CAM_FRONT_RIGHT",
            (1.5508477543, -0.493404796419, 1.49574800619),
            (0.2060347966337182, -0.2026940577919598, 0.6824507824531167, -0.6713610884174485),
            1260.8474446004698,
            807.968244525554,
            495.3344268742088,
        ),
        _camera(
            "CAM_FRONT_LEFT",
            (1.52387798135, 0.494631336551, 1.50932822144),
            (0.6757265034669446, -0.6736266522251881, 0.21214015046209478, -0.21122827103904068),
            1272.5979470598488,
            826.6154927353808,
            479.75165386361925,
        ),
        _camera(
            "CAM_BACK",
            (0.0283260309358, 0.00345136761476, 1.57910346144),
            (0.5037872666382278, -0.49740249788611096, -0.4941850223835201, 0.5045496097725578),
            809.2209905677063,
            829.2196003259838,
            481.77842384512485,
        ),
        _camera(
            "CAM_BACK_LEFT",
            (1.03569100218, 0.484795032713, 1.59097014818),
            (0.6924185592174665, -0.7031619420114925, -0.11648342771943819, 0.11203317912370753),
            1256.7414812095406,
            792.1125740759628,
            492.7757465151356,
        ),
        _camera(
            "CAM_BACK_RIGHT",
            (1.0148780988, -0.480568219723, 1.56239545128),
            (0.12280980120078765, -0.132400842670559, -0.7004305821388234, 0.690496031265798),
            1259.5137405846733,
            807.2529053838625,
            501.19579884916527,
        ),
    )
}

NUSCENES_LIDAR = SensorCalibration(
    LIDAR_NAME,
    (0.943713, 0.0, 1.84023),
    (0.7077955119163518, -0.006492242056004365, 0.010646214713995808, -0.7063073142877817),
)


def T_camera_from_bev(camera: SensorCalibration, lidar: SensorCalibration) -> np.ndarray:
    """4x4 transform from the BEV (LiDAR) frame to a camera's optical frame."""
    return invert_transform(camera.T_base_from_sensor) @ lidar.T_base_from_sensor


#: Height of the ground in the BEV frame with the nuScenes ``LIDAR_TOP`` mounting, metres: the
#: ego frame's origin is on the ground (nuScenes ego poses have z = 0 on the road, and so has
#: ``maptr-synth``), the LiDAR 1.84 m above it. The mounting's tilt of about 1 degree makes
#: the true ground a slightly inclined plane of the BEV frame
#: (``maptr_ros.data.map_gt.ground_points``).
GROUND_Z_BEV: float = -float(NUSCENES_LIDAR.translation[2])
