"""The project's own TF buffer: chains, interpolation, no extrapolation, waiting for a stamp."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from geometry_msgs.msg import TransformStamped
from tf2_msgs.msg import TFMessage

from maptr_ros.frames import invert_transform, matrix_to_quaternion, quaternion_to_matrix
from maptr_ros.ros.messages import ns_to_stamp
from maptr_ros.ros.tf_buffer import TransformBuffer, TransformError, slerp


def yaw_matrix(yaw: float, translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = translation
    return T


def tf(parent: str, child: str, T: np.ndarray, stamp_ns: int = 0, wxyz=None) -> TransformStamped:
    out = TransformStamped()
    out.header.frame_id, out.child_frame_id = parent, child
    out.header.stamp = ns_to_stamp(stamp_ns)
    out.transform.translation.x, out.transform.translation.y, out.transform.translation.z = (
        float(v) for v in T[:3, 3]
    )
    w, x, y, z = matrix_to_quaternion(T[:3, :3]) if wxyz is None else wxyz
    out.transform.rotation.w, out.transform.rotation.x = float(w), float(x)
    out.transform.rotation.y, out.transform.rotation.z = float(y), float(z)
    return out


def test_a_chain_through_the_tree_composes_and_inverts():
    rng = np.random.default_rng(0)
    T_base_from_cam = yaw_matrix(0.7, (1.5, 0.2, 1.4))
    T_base_from_lidar = yaw_matrix(-1.5, (0.9, 0.0, 1.8))
    T_cam_from_optical = yaw_matrix(0.3, rng.normal(size=3))
    buffer = TransformBuffer()
    buffer.add(
        TFMessage(
            transforms=[
                tf("base_link", "cam", T_base_from_cam),
                tf("base_link", "lidar", T_base_from_lidar),
                tf("cam", "cam_optical", T_cam_from_optical),
            ]
        ),
        static=True,
    )
    got = buffer.lookup("lidar", "cam_optical").matrix
    want = invert_transform(T_base_from_lidar) @ T_base_from_cam @ T_cam_from_optical
    np.testing.assert_allclose(got, want, atol=1e-12)
    back = buffer.lookup("cam_optical", "lidar").matrix
    np.testing.assert_allclose(back, invert_transform(want), atol=1e-12)
    np.testing.assert_allclose(buffer.lookup("cam", "cam").matrix, np.eye(4))
    rotation = buffer.lookup("base_link", "cam_optical").rotation_wxyz
    np.testing.assert_allclose(
        quaternion_to_matrix(rotation), (T_base_from_cam @ T_cam_from_optical)[:3, :3], atol=1e-12
    )
    assert buffer.frames() == {"base_link", "cam", "lidar", "cam_optical"}


def test_unknown_and_unconnected_frames_are_errors_of_their_kind():
    buffer = TransformBuffer()
    buffer.add(TFMessage(transforms=[tf("a", "b", np.eye(4)), tf("c", "d", np.eye(4))]), True)
    with pytest.raises(TransformError, match="'nowhere' is not in TF") as exc:
        buffer.lookup("a", "nowhere")
    assert exc.value.kind == "unknown_frame"
    with pytest.raises(TransformError) as exc:
        buffer.lookup("a", "d")
    assert exc.value.kind == "not_connected"


def test_dynamic_edges_interpolate_and_never_extrapolate():
    buffer = TransformBuffer()
    for k, yaw in enumerate((0.0, 0.4)):
        T = yaw_matrix(yaw, (10.0 * k, 0.0, 0.0))
        buffer.add(TFMessage(transforms=[tf("map", "base_link", T, k * 10**8)]))
    mid = buffer.lookup("map", "base_link", 25_000_000)  # a quarter of the way
    np.testing.assert_allclose(mid.matrix[:3, 3], [2.5, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(mid.matrix, yaw_matrix(0.1, (2.5, 0.0, 0.0)), atol=1e-9)
    latest = buffer.lookup("map", "base_link")
    np.testing.assert_allclose(latest.matrix[:3, 3], [10.0, 0.0, 0.0])
    for stamp in (-1, 10**8 + 1):
        with pytest.raises(TransformError) as exc:
            buffer.lookup("map", "base_link", stamp)
        assert exc.value.kind == "extrapolation"


def test_the_quaternion_keeps_the_sign_its_source_gave():
    buffer = TransformBuffer()
    T = yaw_matrix(2.0, (1.0, 2.0, 0.0))
    negative = -matrix_to_quaternion(T[:3, :3])  # the same rotation, w < 0
    buffer.add(TFMessage(transforms=[tf("map", "base_link", T, 5, wxyz=negative)]))
    got = buffer.lookup("map", "base_link", 5)
    np.testing.assert_allclose(got.rotation_wxyz, negative, atol=1e-15)
    np.testing.assert_allclose(got.matrix, T, atol=1e-12)


def test_slerp_takes_the_short_way_in_the_first_hemisphere():
    q0 = matrix_to_quaternion(yaw_matrix(0.1)[:3, :3])
    q1 = -matrix_to_quaternion(yaw_matrix(0.3)[:3, :3])
    half = slerp(q0, q1, 0.5)
    assert half[0] > 0
    np.testing.assert_allclose(quaternion_to_matrix(half), yaw_matrix(0.2)[:3, :3], atol=1e-12)


def test_a_newer_static_transform_replaces_the_old_one():
    buffer = TransformBuffer()
    buffer.add(TFMessage(transforms=[tf("base_link", "cam", yaw_matrix(0.0))]), static=True)
    shifted = yaw_matrix(0.0, (1.0, 0.0, 0.0))
    buffer.add(TFMessage(transforms=[tf("base_link", "cam", shifted)]), static=True)
    np.testing.assert_allclose(buffer.lookup("base_link", "cam", 123).matrix, shifted)


def test_a_lookup_waits_for_a_stamp_still_to_come_but_not_for_an_unknown_frame():
    buffer = TransformBuffer()
    buffer.add(TFMessage(transforms=[tf("map", "base_link", np.eye(4), 0)]))
    later = yaw_matrix(0.0, (3.0, 0.0, 0.0))

    def publish_later() -> None:
        time.sleep(0.2)
        buffer.add(TFMessage(transforms=[tf("map", "base_link", later, 10**9)]))

    thread = threading.Thread(target=publish_later)
    thread.start()
    got = buffer.lookup("map", "base_link", 10**9, timeout_s=60.0)  # returns when it arrives
    thread.join()
    np.testing.assert_allclose(got.matrix, later)
    start, timeout_s = time.monotonic(), 3600.0
    with pytest.raises(TransformError):
        buffer.lookup("odom", "base_link", 10**9, timeout_s=timeout_s)
    assert time.monotonic() - start < timeout_s  # no waiting for a frame nobody publishes


def test_malformed_transforms_are_ignored():
    bad = tf("map", "base_link", np.eye(4), 0, wxyz=(0.0, 0.0, 0.0, 0.0))
    unnamed = tf("", "base_link", np.eye(4), 0)
    buffer = TransformBuffer()
    buffer.add(TFMessage(transforms=[bad, unnamed]))
    assert buffer.frames() == set()
