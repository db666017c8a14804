"""Topic names and patterns shared by the node and the bag tools (one place for each)."""

from __future__ import annotations

from collections.abc import Collection

#: Per-camera input topics; ``{camera}`` is the camera name, e.g. ``/CAM_FRONT/image_raw``.
IMAGE_TOPIC = "/{camera}/image_raw"
COMPRESSED_TOPIC = "/{camera}/image_raw/compressed"
CAMERA_INFO_TOPIC = "/{camera}/camera_info"

#: The node's outputs.
ELEMENTS_TOPIC = "/hd_map/elements"
MARKERS_TOPIC = "/hd_map/markers"
#: The tracked elements accumulated in the tracking frame (node parameter ``local_map``).
LOCAL_MAP_TOPIC = "/hd_map/local_map"
DIAGNOSTICS_TOPIC = "/diagnostics"
#: Their message types, as rosbag2 names them.
ELEMENTS_TYPE = "maptr_msgs/msg/MapElementArray"
MARKERS_TYPE = "visualization_msgs/msg/MarkerArray"

#: The camera input type (``maptr_ros.ros.images.INPUT_TYPES``) of each image message type,
#: as rosbag2 names them: what the bag tools decode a camera topic as.
IMAGE_INPUT_TYPES: dict[str, str] = {
    "sensor_msgs/msg/Image": "raw",
    "sensor_msgs/msg/CompressedImage": "compressed",
}


def image_input_type(msgtype: str) -> str:
    """The camera input type of a bag's image message type (``raw`` for any other type:
    its decoder then says what is wrong with the message)."""
    return IMAGE_INPUT_TYPES.get(msgtype, "raw")


#: Ground truth in bags made by ``maptr-bag convert``.
GT_TOPIC = "/hd_map/gt"
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
CLOCK_TOPIC = "/clock"


def parse_camera_topic(topic: str, cameras: Collection[str]) -> tuple[str, str] | None:
    """``(camera, kind)`` of a camera input topic, kind ``image`` or ``info``; None for any
    other topic or a camera not in ``cameras``."""
    for camera in cameras:
        if topic in (IMAGE_TOPIC.format(camera=camera), COMPRESSED_TOPIC.format(camera=camera)):
            return camera, "image"
        if topic == CAMERA_INFO_TOPIC.format(camera=camera):
            return camera, "info"
    return None
