"""What a recorded bag holds for making a dataset: its cameras, their stamps and calibration,
and the whole of its TF.

A camera is any topic of type ``sensor_msgs/msg/Image`` or ``CompressedImage``; its name is
the first part of the topic (``/cam_front/image_raw/compressed`` is ``cam_front``), its
``CameraInfo`` the ``sensor_msgs/msg/CameraInfo`` topic with the same first part. Image
stamps are read straight from the CDR header (no decoding of the pixels); ``/tf`` and
``/tf_static`` go into a ``TransformBuffer`` that keeps the whole recording.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from maptr_ros.bag.errors import BagError
from maptr_ros.bag.io import ReadReport, read_bag
from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES
from maptr_ros.ros.images import InvalidMessageError, intrinsics_from_camera_info
from maptr_ros.ros.tf_buffer import TransformBuffer
from maptr_ros.ros.topics import IMAGE_INPUT_TYPES, TF_STATIC_TOPIC, TF_TOPIC

CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"


def header_stamp_ns(cdr: bytes) -> int:
    """The ``header.stamp`` (ns) of a CDR-serialised message that starts with a ``Header``."""
    little = len(cdr) > 1 and cdr[1] & 1
    sec, nanosec = struct.unpack_from("<iI" if little else ">iI", cdr, 4)
    return sec * 1_000_000_000 + nanosec


def camera_of_topic(topic: str) -> str:
    """A camera's name: the first part of its topic."""
    return topic.strip("/").split("/")[0]


@dataclass
class CameraStream:
    """One camera of a bag.

    Attributes:
        name: the camera's name (first part of its topic).
        topic, msgtype: its image topic and type.
        stamps_ns: ``(N,)`` header stamps of its images, ascending.
        frame_id: the frame its images and ``CameraInfo`` carry.
        intrinsics: ``(3, 3)`` from its first ``CameraInfo`` (None: it has none).
        width, height: image size from that ``CameraInfo``.
        distortion: its distortion coefficients (the images are used as recorded).
        image_format: ``jpeg``, ``png`` or ``raw``.
    """

    name: str
    topic: str
    msgtype: str
    stamps_ns: np.ndarray
    frame_id: str = ""
    intrinsics: np.ndarray | None = None
    width: int = 0
    height: int = 0
    distortion: tuple[float, ...] = ()
    image_format: str = "raw"


@dataclass
class Recording:
    """A bag's cameras and TF (see the module docstring)."""

    path: Path
    cameras: dict[str, CameraStream]
    tf: TransformBuffer
    dynamic_frames: set[str] = field(default_factory=set)
    static_frames: set[str] = field(default_factory=set)
    report: ReadReport | None = None


def _image_format(msg: Any, msgtype: str) -> str:
    if msgtype.endswith("/Image"):
        return "raw"
    fmt = str(msg.format).lower()
    return "png" if "png" in fmt else "jpeg"


def _take_camera_info(stream: CameraStream, info: Any, path: Path) -> None:
    try:
        k, width, height = intrinsics_from_camera_info(info)
    except InvalidMessageError as exc:
        msg = f"bag {path}: camera {stream.name}'s camera_info is unusable: {exc}"
        raise BagError(msg) from None
    stream.intrinsics, stream.width, stream.height = k, width, height
    stream.distortion = tuple(float(v) for v in info.d)
    stream.frame_id = str(info.header.frame_id) or stream.frame_id


def message_count(path: Path) -> int | None:
    """How many messages a bag's metadata says it holds (None when it cannot say)."""
    from rosbags.rosbag2 import Reader

    try:
        with Reader(path) as reader:
            return int(reader.message_count)
    except Exception:  # a damaged bag: read_bag reports what is wrong with it
        return None


def scan_recording(
    path: str | Path, cameras: Sequence[str] | None = None, progress: bool = False
) -> Recording:
    """Read a bag's image stamps, camera calibration and TF (``cameras``: only these), with a
    progress bar if asked.

    Raises BagError for a bag that cannot be read, one without a camera, or a named camera
    that is not in it.
    """
    path = Path(path)
    report = ReadReport(path)
    tf = TransformBuffer(cache_seconds=math.inf)
    stamps: dict[str, list[int]] = {}
    streams: dict[str, CameraStream] = {}
    infos: dict[str, Any] = {}
    dynamic: set[str] = set()
    static: set[str] = set()
    wanted = set(cameras) if cameras else None
    total = message_count(path) if progress else None
    messages = tqdm(read_bag(path, report=report), total=total, desc=f"reading {path.name}",
                    unit="msg", disable=not progress, leave=False)  # fmt: skip
    for message in messages:
        if message.msgtype in IMAGE_INPUT_TYPES:
            name = camera_of_topic(message.topic)
            if wanted is not None and name not in wanted:
                continue
            if name not in streams:
                first = message.decode()
                streams[name] = CameraStream(
                    name, message.topic, message.msgtype, np.zeros(0, np.int64),
                    frame_id=str(first.header.frame_id),
                    image_format=_image_format(first, message.msgtype),
                )  # fmt: skip
                stamps[name] = []
            elif streams[name].topic != message.topic:
                continue  # the same camera on a second topic (raw beside compressed)
            stamps[name].append(header_stamp_ns(message.data))
        elif message.msgtype == CAMERA_INFO_TYPE:
            name = camera_of_topic(message.topic)
            if name not in infos:
                infos[name] = message.decode()
        elif message.topic in (TF_TOPIC, TF_STATIC_TOPIC):
            msg = message.decode()
            is_static = message.topic == TF_STATIC_TOPIC
            tf.add(msg, static=is_static)
            (static if is_static else dynamic).update(
                f"{t.header.frame_id}>{t.child_frame_id}" for t in msg.transforms
            )
    if wanted is not None and wanted - set(streams):
        missing = ", ".join(sorted(wanted - set(streams)))
        msg = (
            f"bag {path} has no images of camera {missing} (it has {', '.join(streams) or 'none'})"
        )
        raise BagError(msg)
    if not streams:
        msg = f"bag {path} has no camera images (sensor_msgs Image or CompressedImage topics)"
        raise BagError(msg)
    for name, stream in streams.items():
        stream.stamps_ns = np.sort(np.asarray(stamps[name], dtype=np.int64))
        if name in infos:
            _take_camera_info(stream, infos[name], path)
    known = [n for n in CAMERA_NAMES if n in streams]  # the nuScenes cameras in their order
    order = list(cameras) if cameras else known + sorted(set(streams) - set(known))
    return Recording(path, {n: streams[n] for n in order}, tf, dynamic, static, report)
