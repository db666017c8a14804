"""The rig calibration recorded in a bag (``/tf_static`` and ``CameraInfo``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from maptr_ros.bag.errors import BagError
from maptr_ros.bag.io import read_bag
from maptr_ros.camera.bev_frame import BASE_LINK_BEV
from maptr_ros.camera.nuscenes_rig import LIDAR_NAME, SensorCalibration
from maptr_ros.camera.rig_calibration import RigCalibration
from maptr_ros.frames import make_transform, matrix_to_quaternion, quaternion_to_matrix
from maptr_ros.ros.topics import CAMERA_INFO_TOPIC, TF_STATIC_TOPIC


def _matrix(transform: object) -> np.ndarray:
    t, q = transform.translation, transform.rotation  # type: ignore[attr-defined]
    return make_transform(quaternion_to_matrix([q.w, q.x, q.y, q.z]), [t.x, t.y, t.z])


def rig_from_bag(path: str | Path, base_frame: str = "base_link") -> RigCalibration:
    """The cameras' poses in ``base_link`` and their intrinsics.

    Uses the first ``/tf_static`` message (transforms from ``base_link`` to each camera) and
    each camera's first ``CameraInfo``. The cameras are those with a ``CameraInfo`` topic
    (``/<camera>/camera_info``), named by the topic; each one's TF frame is the
    ``frame_id`` of its ``CameraInfo`` (else the camera's name). A bag without CameraInfo
    takes every child frame of ``base_link`` as a camera. The BEV frame is nuScenes'
    ``LIDAR_TOP`` where ``/tf_static`` has one, else ``base_link``'s grid; the node takes
    the model's own in any case (``maptr_ros.camera.bev_frame``).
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

    def sensor(
        name: str, intrinsics: object = None, frame: str | None = None
    ) -> SensorCalibration:
        T = poses[frame or name]
        quat = tuple(float(v) for v in matrix_to_quaternion(T[:3, :3]))
        trans = tuple(float(v) for v in T[:3, 3])
        if intrinsics is None:
            return SensorCalibration(name, trans, quat)  # type: ignore[arg-type]
        k = np.asarray(intrinsics.k, dtype=np.float64).reshape(3, 3)  # type: ignore[attr-defined]
        rows = tuple(tuple(float(v) for v in row) for row in k)
        width, height = int(intrinsics.width), int(intrinsics.height)  # type: ignore[attr-defined]
        return SensorCalibration(name, trans, quat, rows, width, height)  # type: ignore[arg-type]

    frames = {camera: str(info.header.frame_id) or camera for camera, info in infos.items()}  # type: ignore[attr-defined]
    if not frames:
        frames = {name: name for name in poses if name != LIDAR_NAME}
    untracked = sorted(camera for camera, frame in frames.items() if frame not in poses)
    if untracked:
        msg = (
            f"bag {path}: {TF_STATIC_TOPIC} has no {base_frame} -> "
            f"{', '.join(frames[c] for c in untracked)} transform (cameras "
            f"{', '.join(untracked)})"
        )
        raise BagError(msg)
    if not frames:
        msg = f"bag {path}: {TF_STATIC_TOPIC} holds no camera"
        raise BagError(msg)
    cameras = {c: sensor(c, infos.get(c), frame) for c, frame in frames.items()}
    frame_ids = {c: frame for c, frame in frames.items() if frame != c}
    bev = sensor(LIDAR_NAME) if LIDAR_NAME in poses else BASE_LINK_BEV
    return RigCalibration(base_frame, bev, cameras, frame_ids)
