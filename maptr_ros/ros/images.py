"""Decoding and validating camera messages with numpy and OpenCV (no cv_bridge).

Functions take message objects (``sensor_msgs/Image``, ``CompressedImage``, ``CameraInfo``)
by their fields only, so they serve the node and the bag tools alike. Every failure raises
``InvalidMessageError`` with a ``kind`` used as the diagnostics counter name.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from maptr_ros.errors import MaptrError

#: Raw encodings the node accepts, with their channel counts.
RAW_ENCODINGS: dict[str, int] = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}
#: OpenCV conversions of the raw encodings other than rgb8 to RGB.
_TO_RGB = {"bgr8": cv2.COLOR_BGR2RGB, "mono8": cv2.COLOR_GRAY2RGB,
           "rgba8": cv2.COLOR_RGBA2RGB, "bgra8": cv2.COLOR_BGRA2RGB}  # fmt: skip


class InvalidMessageError(MaptrError, ValueError):
    """A camera message that cannot be used; ``kind`` names the reason."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def raw_image_to_rgb(msg: Any) -> np.ndarray:
    """A ``sensor_msgs/Image`` as ``(H, W, 3)`` uint8 RGB; honours ``step`` padding."""
    encoding = str(msg.encoding).lower()
    channels = RAW_ENCODINGS.get(encoding)
    if channels is None:
        msg_ = f"unsupported encoding {msg.encoding!r} (expected {', '.join(RAW_ENCODINGS)})"
        raise InvalidMessageError("bad_encoding", msg_)
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    data = msg.data
    size = len(data)
    if height <= 0 or width <= 0:
        msg_ = f"image size {width}x{height} is empty"
        raise InvalidMessageError("bad_size", msg_)
    if step < width * channels:
        msg_ = f"step {step} is shorter than a row of {width} {encoding} pixels"
        raise InvalidMessageError("bad_size", msg_)
    if size != step * height:
        msg_ = f"data has {size} bytes, but height {height} x step {step} = {step * height}"
        raise InvalidMessageError("bad_size", msg_)
    buffer = np.frombuffer(
        bytes(data) if not isinstance(data, bytes | bytearray) else data, np.uint8
    )
    rows = buffer.reshape(height, step)[:, : width * channels]
    if encoding == "rgb8":
        return np.ascontiguousarray(rows).reshape(height, width, 3)
    # OpenCV's SIMD conversions: numpy copies of channel-reversed views are several times
    # slower. cvtColor wants each row contiguous, which padded rows are.
    pixels = rows.reshape(height, width, channels) if channels > 1 else rows
    return cv2.cvtColor(pixels, _TO_RGB[encoding])


_REDUCED_FLAGS = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
                  8: cv2.IMREAD_REDUCED_COLOR_8}  # fmt: skip


def compressed_image_to_rgb(msg: Any, reduction: int = 1) -> np.ndarray:
    """A ``sensor_msgs/CompressedImage`` (JPEG or PNG) as ``(H, W, 3)`` uint8 RGB.

    ``reduction`` of 2, 4 or 8 decodes a JPEG directly at 1/2, 1/4 or 1/8 size (the DCT
    scaling of libjpeg), several times faster than a full decode followed by a resize.
    """
    fmt = str(msg.format).lower()
    if fmt and not any(k in fmt for k in ("jpeg", "jpg", "png")):
        msg_ = f"unsupported compressed format {msg.format!r} (expected jpeg or png)"
        raise InvalidMessageError("bad_encoding", msg_)
    data = np.frombuffer(msg.data, np.uint8)
    if data.size == 0:
        raise InvalidMessageError("corrupt_image", "compressed image has no data")
    flag = _REDUCED_FLAGS.get(reduction, cv2.IMREAD_COLOR)
    image = cv2.imdecode(data, flag)
    if image is None or image.ndim != 3:
        msg_ = f"compressed image ({data.size} bytes, format {msg.format!r}) does not decode"
        raise InvalidMessageError("corrupt_image", msg_)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


#: A camera image decoder: the message and the JPEG decode reduction (raw images ignore it)
#: to ``(H, W, 3)`` uint8 RGB.
ImageDecoder = Callable[[Any, int], np.ndarray]

#: The decoder of each camera input type (the node's ``input_type`` parameter).
IMAGE_DECODERS: dict[str, ImageDecoder] = {
    "raw": lambda msg, _reduction: raw_image_to_rgb(msg),
    "compressed": compressed_image_to_rgb,
}
#: The camera input types: ``raw`` (``sensor_msgs/Image``), ``compressed`` (JPEG or PNG).
INPUT_TYPES: tuple[str, ...] = tuple(IMAGE_DECODERS)


def image_decoder(input_type: str) -> ImageDecoder:
    """The decoder of a camera input type; ValueError for another name."""
    if input_type not in IMAGE_DECODERS:
        msg = f"input_type must be one of {', '.join(INPUT_TYPES)}, got {input_type!r}"
        raise ValueError(msg)
    return IMAGE_DECODERS[input_type]


def intrinsics_from_camera_info(msg: Any) -> tuple[np.ndarray, int, int]:
    """The ``(3, 3)`` camera matrix and the image width, height of a ``CameraInfo``."""
    k = np.asarray(msg.k, dtype=np.float64)
    width, height = int(msg.width), int(msg.height)
    if k.shape != (9,) or not np.all(np.isfinite(k)):
        raise InvalidMessageError(
            "bad_camera_info", f"CameraInfo.k is not 9 finite numbers: {list(k)}"
        )
    k = k.reshape(3, 3)
    if k[0, 0] <= 0 or k[1, 1] <= 0 or k[2, 2] != 1.0:
        msg_ = f"CameraInfo.k is not a camera matrix (fx {k[0, 0]}, fy {k[1, 1]}, k22 {k[2, 2]})"
        raise InvalidMessageError("bad_camera_info", msg_)
    if width <= 0 or height <= 0:
        raise InvalidMessageError("bad_camera_info", f"CameraInfo size {width}x{height} is empty")
    return k, width, height
