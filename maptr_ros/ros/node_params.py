"""The mapper node's parameters: one table, declared with descriptors.

Parameters marked ``runtime`` take effect when set on the running node (``ros2 param set
/mapper score_threshold 0.5``) through the node's parameter callbacks; every other one is
declared read-only, so setting it on the running node is refused with a reason instead of
being silently ignored. Defaults are repeated in ``config/mapper.yaml`` for users; a test
keeps the two in step.

The node is created with ``automatically_declare_parameters_from_overrides`` so that it sees
every parameter given to it (``-p``, ``--params-file``); ``declare_parameters`` then declares
the table's with their descriptors and returns the names of the others, which the node
names in one warning each (with the nearest declared name) and ignores.
"""

from __future__ import annotations

import difflib
import re
from typing import NamedTuple

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterValueException, ParameterException
from rclpy.node import Node

from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES
from maptr_ros.elements import SCORE_THRESHOLD
from maptr_ros.errors import MaptrError
from maptr_ros.ros.images import INPUT_TYPES
from maptr_ros.ros.qos_match import INPUT_QOS_CHOICES
from maptr_ros.ros.stamped_tf import TF_TIMEOUT_S
from maptr_ros.ros.topics import CAMERA_INFO_TOPIC, COMPRESSED_TOPIC, IMAGE_TOPIC


class NodeParameterError(MaptrError, ValueError):
    """A parameter given to the node has a value it cannot take."""


class ParameterSpec(NamedTuple):
    """One parameter: name, default, description, (low, high) range, changeable at run time."""

    name: str
    default: object
    description: str
    value_range: tuple[float, float] | None = None
    runtime: bool = False


PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec(
        "cameras",
        list(CAMERA_NAMES),
        "camera names, a subset of the model's cameras; not given: all of the model's",
    ),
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
        "score_threshold",
        SCORE_THRESHOLD,
        "elements scoring below this are not published",
        (0.0, 1.0),
        True,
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
    ParameterSpec("min_cameras", 1, "the fewest cameras a set may have", (1, 32), True),
    ParameterSpec(
        "output_frame",
        "base_link",
        "frame of the output; extrinsics are looked up relative to it at the images' stamp",
    ),
    ParameterSpec(
        "tf_timeout",
        TF_TIMEOUT_S,
        "how long a camera set waits for TF that covers its stamp, s; then the newest",
        (0.0, 10.0),
    ),
    ParameterSpec(
        "odom_frame", "", "fixed frame of the ego pose for can_bus; empty: 'map', else 'odom'"
    ),
    ParameterSpec(
        "rig",
        "",
        "rig file: camera names, intrinsics until CameraInfo, mountings TF lacks; "
        "empty: the checkpoint's rig",
    ),
    ParameterSpec(
        "tracking", True, "give elements ids that persist across sets; false: every id is 0"
    ),
    ParameterSpec(
        "tracking_frame",
        "odom",
        "fixed frame the element tracks live in (ego motion from TF); absent: no compensation",
    ),
    ParameterSpec(
        "tracking_max_chamfer",
        1.5,
        "largest Chamfer distance at which an element continues a track, m",
        (0.01, 100.0),
    ),
    ParameterSpec("tracking_birth_hits", 1, "sets in a row before a track gets its id", (1, 1000)),
    ParameterSpec(
        "tracking_death_misses", 3, "sets in a row without a match that end a track", (1, 1000)
    ),
    ParameterSpec(
        "tracking_hold_misses",
        0,
        "sets in a row a missed track is still published (below tracking_death_misses)",
        (0, 999),
    ),
    ParameterSpec(
        "tracking_smoothing",
        0.0,
        "weight of a track's previous geometry in the published one; 0: none",
        (0.0, 0.99),
    ),
    ParameterSpec(
        "tracking_publish_tentative",
        True,
        "publish the elements of tracks without an id yet (id 0)",
    ),
    ParameterSpec("local_map", False, "publish /hd_map/local_map (needs tracking)"),
    ParameterSpec(
        "local_map_radius",
        100.0,
        "local map: elements kept within this distance, m",
        (1.0, 10000.0),
    ),
    ParameterSpec(
        "local_map_max_elements", 500, "local map: most elements kept (farthest go)", (1, 100000)
    ),
    ParameterSpec(
        "calibration_file", "", "rig calibration YAML instead of TF; empty: extrinsics from TF"
    ),
    ParameterSpec(
        "diagnostics_period", 1.0, "seconds between /diagnostics messages", (0.05, 60.0), True
    ),
    ParameterSpec(
        "autostart",
        True,
        "configure and activate at start-up; false: wait for lifecycle transitions",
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
#: Parameters rclpy declares on every node itself.
ROS_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})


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


def declare_parameters(node: Node, given: set[str] | None = None) -> list[str]:
    """Declare every parameter of the table on ``node`` (with the value given to the node,
    if any) and undeclare the others it was given; returns their names. ``given``, if
    passed, receives the names of the table's parameters that were given to the node.

    Raises:
        NodeParameterError: a value of the wrong type, outside its range or its choices.
    """
    for spec in PARAMETERS:
        if node.has_parameter(spec.name):  # declared from an override, without descriptor
            node.undeclare_parameter(spec.name)
            if given is not None:
                given.add(spec.name)
        try:
            node.declare_parameter(spec.name, spec.default, descriptor(spec))
        except ParameterException as exc:
            raise NodeParameterError(_refusal(spec, exc)) from None
    for name, allowed in CHOICES.items():
        value = node.get_parameter(name).value
        if value not in allowed:
            msg = f"parameter {name} must be {' or '.join(map(repr, allowed))}, not {value!r}"
            raise NodeParameterError(msg)
    known = {spec.name for spec in PARAMETERS} | ROS_PARAMETERS
    unknown = [name for name in node.list_parameters([], 0).names if name not in known]
    for name in unknown:
        node.undeclare_parameter(name)
    return unknown


def _refusal(spec: ParameterSpec, error: ParameterException) -> str:
    """One line for rclpy's refusal of a parameter's value (out of range, wrong type)."""
    reason = str(error).strip().splitlines()[0].removesuffix(f": {spec.name}")
    value = re.match(r"Invalid parameter value \((.*)\) for parameter", reason)
    if isinstance(error, InvalidParameterValueException) and value and spec.value_range:
        low, high = spec.value_range
        return f"parameter {spec.name} must be in [{low}, {high}], not {value[1]}"
    return f"parameter {spec.name}: {reason}"


def unknown_parameter_warning(name: str) -> str:
    """``unknown parameter 'x' (did you mean 'y'?); ignored`` (the hint when one is near)."""
    near = difflib.get_close_matches(name, [spec.name for spec in PARAMETERS], n=1)
    hint = f" (did you mean {near[0]!r}?)" if near else ""
    return f"unknown parameter {name!r}{hint}; ignored"
