"""The rig calibration recorded in a bag (``/tf_static`` and ``CameraInfo``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from maptr_ros.bag.errors import BagError
from maptr_ros.bag.io import read_bag
from maptr_ros.camera.nuscenes_rig import LIDAR_NAME, SensorCalibration
from maptr_ros.camera.rig_calibration import RigCalibration
from maptr_ros.frames import make_transform, matrix_to_quaternion, quaternion_to_matrix
from maptr_ros.ros.topics import CAMERA_INFO_TOPIC, TF_STATIC_TOPIC


def _matrix(transform: object) -> np.ndarray:
    t, q = transform.translation, transform.rotation  # type: ignore[attr-defined]
    return make_transform(quaternion_to_matrix([q.w, q.x, q.y, q.z]), [t.x, t.y, t.z])


def rig_from_bag(path: str | Path, base_frame: str = "base_link") -> RigCalibration:
    """The cameras' and the BEV frame's poses in ``base_link`` and the cameras' intrinsics.

    Uses the first ``/tf_static`` message (transforms from ``base_link`` to each camera and to
    ``LIDAR_TOP``, the BEV frame) and each camera's first ``CameraInfo``.
    """
    static = None
    infos: dict[str, object] = {}
    for message in read_bag(path):
        if message.topic == TF_STATIC_TOPIC and static is None:
            static = message.decode()
        elif message.topic.endswith("/camera_info"):
            camera = message.topic.split("/")[1]
            if message.topic == CAMERA_INFO_TOPIC.format(camera=camera) and camera not in infos:
                infos[camera] = message.decode()
    if static is None:
        msg = f"bag {path} has no {TF_STATIC_TOPIC}: cannot tell where the cameras are"
        raise BagError(msg)
    poses = {
        tf.child_frame_id: _matrix(tf.transform)
        for tf in static.transforms
        if tf.header.frame_id == base_frame
    }
    if LIDAR_NAME not in poses:
        msg = f"bag {path}: {TF_STATIC_TOPIC} has no {base_frame} -> {LIDAR_NAME} transform"
        raise BagError(msg)

    def sensor(name: str, intrinsics: object = None) -> SensorCalibration:
        T = poses[name]
        quat = tuple(float(v) for v in matrix_to_quaternion(T[:3, :3]))
        trans = tuple(float(v) for v in T[:3, 3])
        if intrinsics is None:
            return SensorCalibration(name, trans, quat)  # type: ignore[arg-type]
        k = np.asarray(intrinsics.k, dtype=np.float64).reshape(3, 3)  # type: ignore[attr-defined]
        rows = tuple(tuple(float(v) for v in row) for row in k)
        width, height = int(intrinsics.width), int(intrinsics.height)  # type: ignore[attr-defined]
        return SensorCalibration(name, trans, quat, rows, width, height)  # type: ignore[arg-type]

    cameras = {name: sensor(name, infos.get(name)) for name in poses if name != LIDAR_NAME}
    if not cameras:
        msg = f"bag {path}: {TF_STATIC_TOPIC} holds no camera"
        raise BagError(msg)
    return RigCalibration(base_frame, sensor(LIDAR_NAME), cameras)
