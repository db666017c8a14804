"""A nuScenes-format dataset (real or synthetic) to a rosbag2 bag.

Per key-frame sample and camera: ``CompressedImage`` with the original JPEG bytes (or a raw
``rgb8`` ``Image``) and ``CameraInfo`` on the node's default topics, stamped with the
sample's timestamp; ``/hd_map/gt`` with the ground truth as a ``MapElementArray`` in
``base_link``. ``/tf`` carries the ego pose (``map`` to ``base_link``) at every camera
``sample_data`` of the scenes, sweeps included (12 Hz on nuScenes), and at every key frame
(the LiDAR's pose, which the images' stamp is), with the quaternion as nuScenes stores it,
each written before the images of its time: a node can difference successive poses for the
network's ``can_bus`` and finds the pose of a camera set when the set arrives.
``/tf_static`` once, at the start, with every camera and the BEV frame (``LIDAR_TOP``)
relative to ``base_link``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from std_msgs.msg import Header
from tf2_msgs.msg import TFMessage
from tqdm import tqdm

from maptr_ros.bag.errors import BagError
from maptr_ros.bag.io import BagWriter
from maptr_ros.camera.nuscenes_rig import LIDAR_NAME
from maptr_ros.data.ego_track import EgoPose, ego_track
from maptr_ros.data.nuscenes import NuScenesReader
from maptr_ros.frames import invert_transform, matrix_to_quaternion
from maptr_ros.ros.cdr import map_elements_cdr
from maptr_ros.ros.messages import ns_to_stamp, output_map
from maptr_ros.ros.topics import (
    CAMERA_INFO_TOPIC,
    COMPRESSED_TOPIC,
    ELEMENTS_TYPE,
    GT_TOPIC,
    IMAGE_TOPIC,
    TF_STATIC_TOPIC,
    TF_TOPIC,
)

BASE_FRAME = "base_link"
MAP_FRAME = "map"
GT_MODEL_ID = "ground_truth"


def transform_msg(
    T_parent_from_child: np.ndarray,
    parent: str,
    child: str,
    stamp: Time,
    rotation_wxyz: np.ndarray | None = None,
) -> TransformStamped:
    """A ``TransformStamped`` for a 4x4 transform from ``child`` to ``parent``; its quaternion
    is ``rotation_wxyz`` where the source gives one (else the matrix's, w >= 0)."""
    out = TransformStamped()
    out.header = Header(stamp=stamp, frame_id=parent)
    out.child_frame_id = child
    t = T_parent_from_child[:3, 3]
    out.transform.translation.x, out.transform.translation.y, out.transform.translation.z = (
        float(t[0]), float(t[1]), float(t[2]),
    )  # fmt: skip
    if rotation_wxyz is None:
        rotation_wxyz = matrix_to_quaternion(T_parent_from_child[:3, :3])
    w, x, y, z = rotation_wxyz
    out.transform.rotation.w, out.transform.rotation.x = float(w), float(x)
    out.transform.rotation.y, out.transform.rotation.z = float(y), float(z)
    return out


def camera_info_msg(intrinsics: np.ndarray, width: int, height: int, header: Header) -> CameraInfo:
    """An undistorted pinhole ``CameraInfo``."""
    info = CameraInfo(header=header, width=int(width), height=int(height))
    info.distortion_model = "plumb_bob"
    info.d = [0.0] * 5
    info.k = [float(v) for v in intrinsics.reshape(-1)]
    info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    p = np.zeros((3, 4))
    p[:, :3] = intrinsics
    info.p = [float(v) for v in p.reshape(-1)]
    return info


def raw_image_msg(jpeg: bytes, header: Header, path: str | Path) -> Image:
    """A raw ``rgb8`` ``Image`` from JPEG bytes."""
    bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        msg = f"image {path} does not decode"
        raise BagError(msg)
    rgb = np.ascontiguousarray(bgr[..., ::-1])
    height, width = rgb.shape[:2]
    return Image(
        header=header, height=height, width=width, encoding="rgb8", step=width * 3,
        data=rgb.tobytes(),
    )  # fmt: skip


def _write_poses(bag: BagWriter, poses: deque[EgoPose], until_ns: int | None) -> None:
    """``/tf`` (``map`` to ``base_link``) of the poses up to ``until_ns`` (None: all), taken
    from the front of ``poses`` (in time order)."""
    while poses and (until_ns is None or poses[0].timestamp * 1000 <= until_ns):
        pose = poses.popleft()
        pose_ns = pose.timestamp * 1000
        tf = transform_msg(
            pose.T_global_from_ego, MAP_FRAME, BASE_FRAME, ns_to_stamp(pose_ns), pose.rotation_wxyz
        )
        bag.write(TF_TOPIC, TFMessage(transforms=[tf]), pose_ns)


def convert(
    dataroot: str | Path,
    version: str,
    out: str | Path,
    scenes: Sequence[str] = (),
    split: str = "all",
    storage: str = "mcap",
    raw_images: bool = False,
    progress: bool = True,
) -> int:
    """Write the key frames of the chosen scenes to a bag; returns the number of samples."""
    reader = NuScenesReader(dataroot, version, split, verbose=False)
    records = [r for r in reader if not scenes or r.scene_name in set(scenes)]
    if not records:
        known = sorted({r.scene_name for r in reader})
        msg = f"no samples for scenes {list(scenes)} in {dataroot}; scenes there: {known}"
        raise BagError(msg)
    records.sort(key=lambda r: r.timestamp)
    poses = deque(ego_track(dataroot, version, {r.scene_name for r in records}))
    with BagWriter(out, storage) as bag:
        first = records[0]
        first_ns = min(first.timestamp, poses[0].timestamp if poses else first.timestamp) * 1000
        static = TFMessage()
        stamp0 = ns_to_stamp(first_ns)
        static.transforms.append(
            transform_msg(first.T_ego_from_bev, BASE_FRAME, LIDAR_NAME, stamp0)
        )
        for cam, T_cam_from_bev in zip(first.camera_names, first.T_camera_from_bev, strict=True):
            T_base_from_cam = first.T_ego_from_bev @ invert_transform(T_cam_from_bev)
            static.transforms.append(transform_msg(T_base_from_cam, BASE_FRAME, cam, stamp0))
        bag.write(TF_STATIC_TOPIC, static, first_ns)
        for record in tqdm(records, desc="writing bag", unit="sample", disable=not progress):
            stamp_ns = record.timestamp * 1000
            stamp = ns_to_stamp(stamp_ns)
            _write_poses(bag, poses, stamp_ns)  # the pose of the set before its images
            for cam, path, (width, height), k in zip(
                record.camera_names,
                record.image_paths,
                record.image_sizes,
                record.intrinsics,
                strict=True,
            ):
                header = Header(stamp=stamp, frame_id=cam)
                # CameraInfo first, so a subscriber has the intrinsics for the first image
                info = camera_info_msg(k, width, height, header)
                bag.write(CAMERA_INFO_TOPIC.format(camera=cam), info, stamp_ns)
                data = Path(path).read_bytes()
                if raw_images:
                    image = raw_image_msg(data, header, path)
                    bag.write(IMAGE_TOPIC.format(camera=cam), image, stamp_ns)
                else:
                    jpeg = CompressedImage(header=header, format="jpeg", data=data)
                    bag.write(COMPRESSED_TOPIC.format(camera=cam), jpeg, stamp_ns)
            gt = output_map(
                reader.map_elements(record),
                record.T_ego_from_bev,
                stamp_ns,
                BASE_FRAME,
                GT_MODEL_ID,
            )
            bag.write_cdr(GT_TOPIC, ELEMENTS_TYPE, map_elements_cdr(gt), stamp_ns)
        _write_poses(bag, poses, None)  # the sweeps after the last key frame
    return len(records)
