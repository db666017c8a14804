"""The mapper node's parameters: one table, declared with descriptors.

Parameters marked ``runtime`` take effect when set on the running node (``ros2 param set
/mapper score_threshold 0.5``) through the node's parameter callbacks; every other one is
declared read-only, so setting it on the running node is refused with a reason instead of
being silently ignored. Defaults are repeated in ``config/mapper.yaml`` for users; a test
keeps the two in step.
"""

from __future__ import annotations

from typing import NamedTuple

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node

from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES
from maptr_ros.ros.images import INPUT_TYPES
from maptr_ros.ros.qos_match import INPUT_QOS_CHOICES
from maptr_ros.ros.topics import CAMERA_INFO_TOPIC, COMPRESSED_TOPIC, IMAGE_TOPIC


class ParameterSpec(NamedTuple):
    """One parameter: name, default, description, (low, high) range, changeable at run time."""

    name: str
    default: object
    description: str
    value_range: tuple[float, float] | None = None
    runtime: bool = False


PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec("cameras", list(CAMERA_NAMES), "camera names, a subset of the model's cameras"),
    ParameterSpec("image_topic", IMAGE_TOPIC, "sensor_msgs/Image topic pattern"),
    ParameterSpec("compressed_topic", COMPRESSED_TOPIC, "CompressedImage topic pattern"),
    ParameterSpec("camera_info_topic", CAMERA_INFO_TOPIC, "CameraInfo topic pattern"),
    ParameterSpec("input_type", "raw", "'raw' (sensor_msgs/Image) or 'compressed' (JPEG/PNG)"),
    ParameterSpec(
        "input_qos",
        "auto",
        "'auto' (match the publishers: reliable when all are), 'reliable', "
        "'best_effort' or 'sensor_data'",
    ),
    ParameterSpec("checkpoint", "", "model checkpoint; empty: the model shipped in models/"),
    ParameterSpec("device", "auto", "'auto' (CUDA when present), 'cpu', 'cuda' or 'cuda:N'"),
    ParameterSpec("precision", "auto", "'auto', 'fp32', 'bf16' or 'fp16'"),
    ParameterSpec(
        "backend", "auto", "'auto', 'eager', 'int8', 'compile', 'onnxruntime' or 'reference'"
    ),
    ParameterSpec(
        "score_threshold", 0.3, "elements scoring below this are not published", (0.0, 1.0), True
    ),
    ParameterSpec(
        "sync_slop", 0.06, "largest stamp spread within a camera set, s", (0.0, 1.0), True
    ),
    ParameterSpec(
        "camera_timeout", 0.5, "a camera silent for this long is left out, s", (0.01, 60.0), True
    ),
    ParameterSpec(
        "max_stamp_skew",
        2.0,
        "frames this far from the other cameras are rejected, s",
        (0.01, 3600.0),
        True,
    ),
    ParameterSpec("min_cameras", 1, "the fewest cameras a set may have", (1, 6), True),
    ParameterSpec(
        "output_frame", "base_link", "frame of the output; extrinsics are looked up relative to it"
    ),
    ParameterSpec(
        "bev_frame",
        "LIDAR_TOP",
        "TF frame of the network's BEV frame (nuScenes LIDAR_TOP); absent: the nuScenes mounting",
    ),
    ParameterSpec(
        "odom_frame", "", "fixed frame of the ego pose for can_bus; empty: 'map', else 'odom'"
    ),
    ParameterSpec(
        "calibration_file", "", "rig calibration YAML instead of TF; empty: extrinsics from TF"
    ),
    ParameterSpec(
        "diagnostics_period", 1.0, "seconds between /diagnostics messages", (0.05, 60.0), True
    ),
    ParameterSpec(
        "debug_offset_m",
        0.0,
        "shift every output point forward by this (tests only)",
        (-100.0, 100.0),
        True,
    ),
)

#: Parameters with a closed set of values.
CHOICES: dict[str, tuple[str, ...]] = {
    "input_type": INPUT_TYPES,
    "input_qos": INPUT_QOS_CHOICES,
}

#: The names that can change on the running node.
RUNTIME = frozenset(p.name for p in PARAMETERS if p.runtime)


def descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of a parameter: description, range, read-only flag."""
    out = ParameterDescriptor(description=spec.description, read_only=not spec.runtime)
    if spec.value_range is not None:
        low, high = spec.value_range
        if isinstance(spec.default, int):
            out.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
        else:
            out.floating_point_range = [FloatingPointRange(from_value=low, to_value=high)]
    if spec.name in CHOICES:
        out.additional_constraints = f"one of {', '.join(CHOICES[spec.name])}"
    if spec.runtime:
        out.additional_constraints = "changeable at run time"
    return out


def declare_parameters(node: Node) -> None:
    """Declare every parameter on ``node``; ValueError for a value outside its choices."""
    for spec in PARAMETERS:
        node.declare_parameter(spec.name, spec.default, descriptor(spec))
    for name, allowed in CHOICES.items():
        value = node.get_parameter(name).value
        if value not in allowed:
            msg = f"parameter {name} must be {' or '.join(map(repr, allowed))}, not {value!r}"
            raise ValueError(msg)
