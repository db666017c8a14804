"""Extrinsics from TF or a calibration file, and can_bus from the ego pose, without DDS."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from geometry_msgs.msg import TransformStamped
from tf2_msgs.msg import TFMessage

from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES
from maptr_ros.camera.rig_calibration import nuscenes_rig
from maptr_ros.can_bus import GRAVITY, can_bus_vector
from maptr_ros.frames import invert_transform, matrix_to_quaternion
from maptr_ros.ros.camera_sync import CameraFrame
from maptr_ros.ros.ego_pose import CanBusInput, fallback_can_bus
from maptr_ros.ros.extrinsics import OutputFrameError, RigExtrinsics, TfExtrinsics
from maptr_ros.ros.messages import ns_to_stamp
from maptr_ros.ros.stamped_tf import StampedTf
from maptr_ros.ros.tf_buffer import TransformBuffer


def tf(parent: str, child: str, T: np.ndarray, stamp_ns: int = 0, wxyz=None) -> TransformStamped:
    out = TransformStamped()
    out.header.frame_id, out.child_frame_id = parent, child
    out.header.stamp = ns_to_stamp(stamp_ns)
    t = out.transform.translation
    t.x, t.y, t.z = (float(v) for v in T[:3, 3])
    w, x, y, z = matrix_to_quaternion(T[:3, :3]) if wxyz is None else wxyz
    r = out.transform.rotation
    r.w, r.x, r.y, r.z = float(w), float(x), float(y), float(z)
    return out


def frames(frame_id=lambda camera: f"{camera.lower()}_optical_frame") -> list[CameraFrame]:
    return [CameraFrame(c, 0, None, None, 0, frame_id(c)) for c in CAMERA_NAMES]


def rig_tf(shift_m: float = 0.0, cameras=CAMERA_NAMES) -> TFMessage:
    """The nuScenes rig on /tf_static under the driver's lower-case names, shifted forward."""
    rig = nuscenes_rig()
    sensors = [(f"{c.lower()}_optical_frame", rig.cameras[c]) for c in cameras]
    out = TFMessage()
    for name, sensor in [*sensors, ("lidar_top", rig.bev)]:
        T = sensor.T_base_from_sensor.copy()
        T[0, 3] += shift_m
        out.transforms.append(tf("base_link", name, T))
    return out


class Reports(list):
    def __call__(self, kind: str, message: str) -> None:
        self.append((kind, message))


def test_tf_extrinsics_follow_the_frame_ids_and_a_shift_of_the_cameras():
    buffer = TransformBuffer()
    buffer.add(rig_tf(), static=True)
    reports = Reports()
    extrinsics = TfExtrinsics(StampedTf(buffer), nuscenes_rig(), "base_link", reports)
    got = extrinsics.resolve(frames(), 0)
    rig = nuscenes_rig()
    for camera in CAMERA_NAMES:
        np.testing.assert_allclose(
            got.T_camera_from_bev[camera], rig.T_camera_from_bev(camera), atol=1e-9
        )
    np.testing.assert_allclose(got.T_output_from_bev, rig.T_base_from_bev, atol=1e-12)
    assert {k for k, _ in reports} == {"extrinsics_from_tf"} and len(reports) == 6
    assert extrinsics.status()["extrinsics_CAM_FRONT"] == "tf cam_front_optical_frame"
    assert extrinsics.status()["extrinsics_BEV"].startswith("model ")  # never a TF frame
    buffer.add(rig_tf(shift_m=1.0), static=True)
    shifted = extrinsics.resolve(frames(), 0)
    T_shift = np.eye(4)
    T_shift[0, 3] = 1.0
    for camera in CAMERA_NAMES:  # the cameras are 1 m further ahead of the BEV grid ...
        T_base_from_camera = T_shift @ rig.cameras[camera].T_base_from_sensor
        expected = invert_transform(T_base_from_camera) @ rig.T_base_from_bev
        np.testing.assert_allclose(shifted.T_camera_from_bev[camera], expected, atol=1e-9)
    # ... which stays where the model's BEV frame is on base_link: the map does not move
    np.testing.assert_allclose(shifted.T_output_from_bev, got.T_output_from_bev, atol=1e-12)
    assert len(reports) == 6  # nothing new to say
    assert extrinsics.counters() == {"extrinsics_fallback": 0, "output_frame_unavailable": 0}


def test_frames_missing_from_tf_fall_back_to_the_rig_once_and_recover():
    buffer = TransformBuffer()
    buffer.add(rig_tf(cameras=CAMERA_NAMES[1:]), static=True)  # no CAM_FRONT
    reports = Reports()
    extrinsics = TfExtrinsics(StampedTf(buffer), nuscenes_rig(), "base_link", reports)
    for _ in range(3):
        got = extrinsics.resolve(frames(), 0)
    fallbacks = [m for k, m in reports if k == "extrinsics_fallback"]
    assert len(fallbacks) == 1 and "CAM_FRONT" in fallbacks[0]
    assert "cam_front_optical_frame" in fallbacks[0] and "/tf_static" in fallbacks[0]
    assert extrinsics.status()["extrinsics_CAM_FRONT"] == "nuScenes rig (fallback)"
    assert extrinsics.counters() == {"extrinsics_fallback": 3, "output_frame_unavailable": 0}
    np.testing.assert_allclose(
        got.T_camera_from_bev["CAM_FRONT"], nuscenes_rig().T_camera_from_bev("CAM_FRONT")
    )
    buffer.add(rig_tf(), static=True)
    extrinsics.resolve(frames(), 0)
    assert reports[-1] == ("extrinsics_from_tf", reports[-1][1]) and "CAM_FRONT" in reports[-1][1]
    unnamed = extrinsics.resolve(frames(lambda camera: ""), 0)
    assert "no frame_id" in reports[-1][1]
    np.testing.assert_allclose(
        unnamed.T_camera_from_bev["CAM_BACK"], nuscenes_rig().T_camera_from_bev("CAM_BACK")
    )


def test_a_frame_id_other_than_the_calibration_files_is_a_warning_not_a_drop():
    reports = Reports()
    extrinsics = RigExtrinsics(nuscenes_rig(), reports, "calibration file rig.yaml")
    for _ in range(4):
        got = extrinsics.resolve(frames(), 0)
    assert len(reports) == 6 and all(k == "frame_id_mismatch" for k, _ in reports)
    assert "'cam_front_optical_frame'" in reports[0][1] and "'CAM_FRONT'" in reports[0][1]
    assert extrinsics.counters() == {"frame_id_mismatch": 24, "output_frame_unavailable": 0}
    np.testing.assert_allclose(
        got.T_camera_from_bev["CAM_BACK"], nuscenes_rig().T_camera_from_bev("CAM_BACK")
    )
    extrinsics.resolve(frames(lambda camera: camera), 0)  # the file's own names: nothing to say
    assert len(reports) == 6


#: A drive at 10 m/s along x in odom, turning 0.2 rad/s, its pose on /tf at 50 Hz.
SPEED_M_S, YAW_RATE, TF_PERIOD_NS = 10.0, 0.2, 20_000_000


def drive_pose(t_ns: int) -> np.ndarray:
    """``T_odom_from_base`` of the drive at ``t_ns``."""
    t = t_ns * 1e-9
    return yaw_pose(YAW_RATE * t, (SPEED_M_S * t, 0.0))


def drive_tf(first_ns: int, last_ns: int) -> TFMessage:
    """The drive's ``odom -> base_link`` from ``first_ns`` to ``last_ns``, at 50 Hz."""
    stamps = range(first_ns, last_ns + 1, TF_PERIOD_NS)
    return TFMessage(transforms=[tf("odom", "base_link", drive_pose(t), t) for t in stamps])


def moving_buffer(last_ns: int) -> TransformBuffer:
    buffer = TransformBuffer()
    buffer.add(rig_tf(), static=True)
    buffer.add(drive_tf(0, last_ns))
    return buffer


def test_tf_extrinsics_are_taken_at_the_images_stamp_between_tf_samples():
    """Images stamped 0.95 s, TF up to 1.2 s (the images came late): the map is placed with
    the pose at 0.95 s, interpolated between the samples at 0.94 and 0.96 s."""
    buffer = moving_buffer(1_200_000_000)
    stamp_ns = 950_000_000
    extrinsics = TfExtrinsics(StampedTf(buffer, 0.0), nuscenes_rig(), "odom")
    got = extrinsics.resolve(frames(), stamp_ns)
    rig = nuscenes_rig()
    expected = drive_pose(stamp_ns) @ rig.T_base_from_bev
    np.testing.assert_allclose(got.T_output_from_bev, expected, atol=2e-4)  # chord of the arc
    assert np.abs(got.T_output_from_bev[:3, 3] - expected[:3, 3]).max() < 0.01
    for camera in CAMERA_NAMES:  # the network's geometry is the rig's, moving or not
        np.testing.assert_allclose(
            got.T_camera_from_bev[camera], rig.T_camera_from_bev(camera), atol=1e-9
        )
    assert extrinsics.tf.counters() == {"tf_newest_fallback": 0}


def test_a_stamp_newer_than_tf_waits_for_it_within_the_timeout():
    buffer = moving_buffer(1_000_000_000)
    stamp_ns = 1_050_000_000
    late = threading.Timer(0.05, buffer.add, (drive_tf(1_020_000_000, 1_100_000_000),))
    late.start()
    try:  # a timeout that only a hang reaches: the outcome is the stamp's pose
        extrinsics = TfExtrinsics(StampedTf(buffer, 60.0), nuscenes_rig(), "odom")
        got = extrinsics.resolve(frames(), stamp_ns)
    finally:
        late.join()
    expected = drive_pose(stamp_ns) @ nuscenes_rig().T_base_from_bev
    np.testing.assert_allclose(got.T_output_from_bev[:3, 3], expected[:3, 3], atol=0.01)
    assert extrinsics.tf.counters() == {"tf_newest_fallback": 0}


def test_tf_that_never_covers_the_stamp_falls_back_to_the_newest_counted_and_said_once():
    buffer = moving_buffer(1_000_000_000)
    reports = Reports()
    stamped = StampedTf(buffer, 0.0, reports)
    extrinsics = TfExtrinsics(stamped, nuscenes_rig(), "odom", reports)
    for k in range(3):
        got = extrinsics.resolve(frames(), 1_500_000_000 + k)
    newest = drive_pose(1_000_000_000) @ nuscenes_rig().T_base_from_bev
    np.testing.assert_allclose(got.T_output_from_bev, newest, atol=1e-9)
    fallbacks = [m for k, m in reports if k == "tf_newest_fallback"]
    assert len(fallbacks) == 1 and "tf_timeout" in fallbacks[0] and "1.500" in fallbacks[0]
    assert stamped.counters() == {"tf_newest_fallback": 3 * 7}  # BEV and six cameras, 3 sets


def test_a_camera_missing_from_tf_falls_back_to_the_rig_in_the_output_frame():
    """The rig is relative to base_link: in odom it is placed with the pose at the stamp."""
    buffer = TransformBuffer()
    buffer.add(rig_tf(cameras=CAMERA_NAMES[1:]), static=True)  # no CAM_FRONT
    buffer.add(drive_tf(0, 1_000_000_000))
    extrinsics = TfExtrinsics(StampedTf(buffer, 0.0), nuscenes_rig(), "odom")
    got = extrinsics.resolve(frames(), 500_000_000)
    np.testing.assert_allclose(
        got.T_camera_from_bev["CAM_FRONT"],
        nuscenes_rig().T_camera_from_bev("CAM_FRONT"),
        atol=1e-9,
    )
    lonely = TfExtrinsics(StampedTf(TransformBuffer(), 0.0), nuscenes_rig(), "odom")
    with pytest.raises(OutputFrameError, match="'odom'"):  # never base_link as odom
        lonely.resolve(frames(), 500_000_000)
    assert lonely.counters()["output_frame_unavailable"] == 1


def test_with_a_calibration_file_another_output_frame_is_reached_through_tf_never_relabelled():
    rig = nuscenes_rig()
    buffer = moving_buffer(1_000_000_000)
    extrinsics = RigExtrinsics(rig, source="calibration file rig.yaml", output_frame="odom",
                               tf=StampedTf(buffer, 0.0))  # fmt: skip
    got = extrinsics.resolve(frames(lambda camera: camera), 500_000_000)
    expected = drive_pose(500_000_000) @ rig.T_base_from_bev
    np.testing.assert_allclose(got.T_output_from_bev, expected, atol=1e-9)  # a sample's stamp
    np.testing.assert_allclose(
        got.T_camera_from_bev["CAM_BACK"], rig.T_camera_from_bev("CAM_BACK"), atol=1e-12
    )
    nowhere = RigExtrinsics(rig, output_frame="map", tf=StampedTf(buffer, 0.0))
    for _ in range(2):
        with pytest.raises(OutputFrameError, match=r"'base_link'.*'map'"):
            nowhere.resolve(frames(lambda camera: camera), 500_000_000)
    assert nowhere.counters()["output_frame_unavailable"] == 2
    same = RigExtrinsics(rig, output_frame="base_link")  # the file's own frame: no TF at all
    np.testing.assert_allclose(same.resolve(frames(), 0).T_output_from_bev, rig.T_base_from_bev)


def yaw_pose(yaw: float, xy) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:2, 3] = xy
    return T


def test_can_bus_from_successive_ego_poses_in_tf():
    """A drive at 5 m/s heading north, sampled at 50 Hz; sets at 10 Hz in between."""
    heading = np.pi / 2
    buffer = TransformBuffer()
    for k in range(100):
        t_ns = k * 20_000_000
        T = yaw_pose(heading, (0.0, 5.0 * t_ns * 1e-9))
        q = -matrix_to_quaternion(T[:3, :3])  # the source's sign: w < 0
        buffer.add(TFMessage(transforms=[tf("odom", "base_link", T, t_ns, wxyz=q)]))
    reports = Reports()
    can_bus = CanBusInput(buffer, "base_link", ("map", "odom"), reports)
    vectors = [can_bus.vector(10_000_000 + k * 100_000_000) for k in range(10)]
    last = vectors[-1]
    assert reports == [("can_bus_from_tf", reports[0][1])] and "odom" in reports[0][1]
    np.testing.assert_allclose(last[:3], 0.0)  # first-frame zeroing, as the reference
    np.testing.assert_allclose(last[3:7], q, atol=1e-12)  # the quaternion as TF gave it
    np.testing.assert_allclose(last[13:16], [5.0, 0.0, 0.0], atol=1e-6)  # forward, ego frame
    np.testing.assert_allclose(last[7:10], [0.0, 0.0, GRAVITY], atol=1e-6)  # no acceleration
    np.testing.assert_allclose(last[10:13], 0.0, atol=1e-9)
    assert last[16] == pytest.approx(heading)
    assert (
        can_bus.status() == "tf odom -> base_link" and can_bus.counters()["can_bus_fallback"] == 0
    )


def test_without_an_ego_pose_can_bus_is_the_documented_fallback_said_once():
    reports = Reports()
    can_bus = CanBusInput(TransformBuffer(), "base_link", ("map", "odom"), reports)
    for k in range(3):
        vector = can_bus.vector(k * 100_000_000)
    np.testing.assert_array_equal(vector, fallback_can_bus())
    np.testing.assert_array_equal(fallback_can_bus(), can_bus_vector(np.eye(4)))
    assert fallback_can_bus()[9] == pytest.approx(GRAVITY) and fallback_can_bus()[16] == 0.0
    assert len(reports) == 1 and reports[0][0] == "can_bus_fallback"
    assert "'map'" in reports[0][1] and "'odom'" in reports[0][1]
    assert can_bus.counters() == {"can_bus_fallback": 3}
