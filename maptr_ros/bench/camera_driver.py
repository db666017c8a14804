"""A camera driver for cross-process tests and the soak benchmark (``maptr-soak``).

Written as a user would write one, on the plain rclpy API only: nothing of the node.

Six raw 640x360 ``rgb8`` cameras on ``/<CAMERA>/image_raw`` with ``CameraInfo``, lower-case
optical frame ids (``cam_front_optical_frame``), the extrinsics (and ``lidar_top``) on
``/tf_static`` only, the QoS given on the command line (default reliable, as a plain
``create_publisher`` offers). It takes commands on stdin, one a line, and answers each on
stdout once done:

* ``stream`` (at start): publish camera sets at the rate, until the next command;
* ``pause``: stop publishing;
* ``burst N``: publish N sets at the rate, answer ``sent N FIRST_NS LAST_NS`` (the stamps);
* ``shift X``: republish ``/tf_static`` with every sensor X metres further forward;
* ``thin CAMERA P``: from now on drop a share P of that camera's images (seeded);
* ``drive V`` (with ``--tf-rate``): from now on ``base_link`` moves along ``odom``'s x axis
  at V m/s; answers ``drive V T0_NS X0`` (the pose is ``x = X0 + V (t - T0_NS)``);
* ``quit``.

With ``--rig RIG.yaml`` the driver is that rig instead: its cameras (topics named by the
rig's camera names), at half the rig's resolution, their mountings on ``/tf_static`` under
``<camera>_optical_frame``, and no ``lidar_top`` at all.

Every set carries one stamp; the images stay the same from set to set. With ``--tf-rate``
the driver is a vehicle: it publishes ``odom -> base_link`` on ``/tf`` at that rate, stamped
with the wall clock (at rest at the origin until ``drive``), and its images are stamped at
capture by the same clock and delivered ``--delay`` seconds later.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

import cv2
import numpy as np
import rclpy
from geometry_msgs.msg import TransformStamped
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from sensor_msgs.msg import CameraInfo, Image
from tf2_msgs.msg import TFMessage

from maptr_ros.camera.nuscenes_rig import (
    CAMERA_NAMES,
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    NUSCENES_CAMERAS,
    NUSCENES_LIDAR,
    SensorCalibration,
)
from maptr_ros.camera.rig_calibration import load_rig
from maptr_ros.frames import matrix_to_quaternion

WIDTH, HEIGHT = 640, 360
BEV_FRAME = "lidar_top"


class Rig:
    """The cameras the driver publishes: nuScenes' six at 640x360, or a rig file's."""

    def __init__(self, path: str | None = None) -> None:
        if path is None:
            self.cameras: dict[str, SensorCalibration] = {
                c: NUSCENES_CAMERAS[c] for c in CAMERA_NAMES
            }
            self.extra: list[tuple[str, SensorCalibration]] = [(BEV_FRAME, NUSCENES_LIDAR)]
            self.sizes = {c: (WIDTH, HEIGHT) for c in CAMERA_NAMES}
            self.full = {c: (IMAGE_WIDTH, IMAGE_HEIGHT) for c in CAMERA_NAMES}
        else:
            rig = load_rig(path)
            self.cameras, self.extra = dict(rig.cameras), []
            self.full = {c: (cam.width, cam.height) for c, cam in rig.cameras.items()}
            self.sizes = {c: (w // 2, h // 2) for c, (w, h) in self.full.items()}

    def info(self, camera: str) -> tuple[int, int, np.ndarray]:
        """Width, height and camera matrix of the camera's published images."""
        (width, height), (full_w, _) = self.sizes[camera], self.full[camera]
        scale = width / full_w
        return width, height, self.cameras[camera].camera_matrix * [[scale], [scale], [1.0]]


def optical_frame(camera: str) -> str:
    """The driver's frame id of a camera: ``cam_front_optical_frame``."""
    return f"{camera.lower()}_optical_frame"


def camera_images(rig: Rig) -> dict[str, np.ndarray]:
    """One fixed (H, W, 3) rgb8 picture per camera: coarse blocks of seeded colours."""
    out = {}
    for index, camera in enumerate(rig.cameras):
        width, height = rig.sizes[camera]
        blocks = np.random.default_rng(index).integers(0, 255, (height // 20, width // 20, 3))
        out[camera] = cv2.resize(blocks.astype(np.uint8), (width, height), cv2.INTER_NEAREST)
    return out


def static_transforms(shift_m: float, stamp, rig: Rig) -> TFMessage:
    """``base_link`` to every optical frame (and ``lidar_top`` for nuScenes), shifted."""
    message = TFMessage()
    sensors = [(optical_frame(c), cam) for c, cam in rig.cameras.items()]
    for child, sensor in [*sensors, *rig.extra]:
        T = sensor.T_base_from_sensor
        tf = TransformStamped()
        tf.header.stamp, tf.header.frame_id, tf.child_frame_id = stamp, "base_link", child
        t = tf.transform.translation
        t.x, t.y, t.z = float(T[0, 3] + shift_m), float(T[1, 3]), float(T[2, 3])
        w, x, y, z = matrix_to_quaternion(T[:3, :3])
        r = tf.transform.rotation
        r.w, r.x, r.y, r.z = float(w), float(x), float(y), float(z)
        message.transforms.append(tf)
    return message


class Motion:
    """The vehicle's ``odom -> base_link``: along x at a speed set by ``drive`` (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.t0_ns, self.x0, self.speed = time.time_ns(), 0.0, 0.0

    def drive(self, speed: float) -> tuple[int, float]:
        """From now on at ``speed`` m/s; the start (T0_NS, X0) of the new leg."""
        with self._lock:
            now_ns = time.time_ns()
            self.x0 = self.x0 + self.speed * (now_ns - self.t0_ns) * 1e-9
            self.t0_ns, self.speed = now_ns, speed
            return self.t0_ns, self.x0

    def transform(self, stamp_ns: int) -> TransformStamped:
        """``odom -> base_link`` at ``stamp_ns`` (not before the current leg)."""
        with self._lock:
            x = self.x0 + self.speed * (stamp_ns - self.t0_ns) * 1e-9
        tf = TransformStamped()
        tf.header.stamp = Time(nanoseconds=stamp_ns).to_msg()
        tf.header.frame_id, tf.child_frame_id = "odom", "base_link"
        tf.transform.translation.x = float(x)
        tf.transform.rotation.w = 1.0
        return tf


class Driver:
    """The publishers and the publishing loop."""

    def __init__(
        self,
        node,
        reliability: ReliabilityPolicy,
        rate_hz: float,
        delay_s: float = 0.0,
        rig: Rig | None = None,
    ) -> None:
        self.node, self.period = node, 1.0 / rate_hz
        self.rig = rig or Rig()
        cameras = list(self.rig.cameras)
        self.delay_ns = int(delay_s * 1e9)
        self.motion: Motion | None = None
        qos = QoSProfile(depth=10, reliability=reliability)
        static_qos = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.tf_pub = node.create_publisher(TFMessage, "/tf_static", static_qos)
        self.image_pubs = {
            c: node.create_publisher(Image, f"/{c}/image_raw", qos) for c in cameras
        }
        self.info_pubs = {
            c: node.create_publisher(CameraInfo, f"/{c}/camera_info", qos) for c in cameras
        }
        self.images = camera_images(self.rig)
        self.thinning: dict[str, float] = {}
        self.rng = np.random.default_rng(0)
        self.next_stamp_ns = time.time_ns()
        self.tf_pub.publish(static_transforms(0.0, node.get_clock().now().to_msg(), self.rig))

    def move(self, tf_rate_hz: float, stop: threading.Event) -> None:
        """Be a vehicle: ``odom -> base_link`` on ``/tf`` at ``tf_rate_hz`` until ``stop``."""
        self.motion = Motion()
        tf_pub = self.node.create_publisher(TFMessage, "/tf", QoSProfile(depth=100))
        next_time = time.monotonic()
        while not stop.is_set():
            tf_pub.publish(TFMessage(transforms=[self.motion.transform(time.time_ns())]))
            next_time += 1.0 / tf_rate_hz
            time.sleep(max(0.0, next_time - time.monotonic()))

    def publish_set(self) -> int:
        if self.motion is not None:  # captured by the wall clock, delivered late
            stamp_ns = time.time_ns() - self.delay_ns
        else:
            stamp_ns = self.next_stamp_ns
            self.next_stamp_ns += int(self.period * 1e9)
        stamp = Time(nanoseconds=stamp_ns).to_msg()
        for camera in self.rig.cameras:
            if self.rng.random() < self.thinning.get(camera, 0.0):
                continue
            width, height, k = self.rig.info(camera)
            info = CameraInfo(width=width, height=height)
            info.k = [float(v) for v in k.reshape(-1)]
            info.header.stamp, info.header.frame_id = stamp, optical_frame(camera)
            self.info_pubs[camera].publish(info)
            rgb = self.images[camera]
            image = Image(height=height, width=width, encoding="rgb8", step=width * 3)
            image.data = rgb.tobytes()
            image.header.stamp, image.header.frame_id = stamp, optical_frame(camera)
            self.image_pubs[camera].publish(image)
        return stamp_ns

    def run(self, count: int | None, stop: threading.Event) -> tuple[int, int]:
        """Publish ``count`` sets (None: until ``stop``) at the rate; first and last stamps."""
        first = last = -1
        sent = 0
        next_time = time.monotonic()
        while (count is None or sent < count) and not stop.is_set():
            last = self.publish_set()
            first = last if first < 0 else first
            sent += 1
            next_time += self.period
            time.sleep(max(0.0, next_time - time.monotonic()))
        return first, last


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reliability", choices=["reliable", "best_effort"], default="reliable")
    parser.add_argument("--rate", type=float, default=10.0)
    parser.add_argument("--tf-rate", type=float, default=0.0, help="odom -> base_link, Hz")
    parser.add_argument("--delay", type=float, default=0.0, help="image delivery delay, s")
    parser.add_argument("--rig", help="publish this rig file's cameras instead of nuScenes'")
    return parser.parse_args(argv)


def setting(driver: Driver, words: list[str]) -> str:
    """Carry out a ``shift``, ``thin`` or ``drive`` command; the answer."""
    command = words[0]
    if command == "shift":
        stamp = driver.node.get_clock().now().to_msg()
        driver.tf_pub.publish(static_transforms(float(words[1]), stamp, driver.rig))
    elif command == "thin":
        driver.thinning[words[1]] = float(words[2])
    elif command == "drive" and driver.motion is not None:
        t0_ns, x0 = driver.motion.drive(float(words[1]))
        return f"drive {words[1]} {t0_ns} {x0!r}"
    return f"ok {command}"


def main(argv: list[str] | None = None) -> None:
    """Run the driver (see the module docstring)."""
    args = parse_args(argv)
    reliability = {
        "reliable": ReliabilityPolicy.RELIABLE,
        "best_effort": ReliabilityPolicy.BEST_EFFORT,
    }[args.reliability]
    rclpy.init()
    node = rclpy.create_node("camera_driver")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    driver = Driver(node, reliability, args.rate, args.delay, Rig(args.rig))
    parked = threading.Event()
    if args.tf_rate > 0:
        threading.Thread(target=driver.move, args=(args.tf_rate, parked), daemon=True).start()
        while driver.motion is None:
            time.sleep(0.01)
    stop = threading.Event()
    streaming = threading.Thread(target=driver.run, args=(None, stop), daemon=True)
    streaming.start()
    try:
        for line in sys.stdin:
            words = line.split()
            if not words:
                continue
            stop.set()
            streaming.join()
            command = words[0]
            if command == "quit":
                break
            if command == "burst":
                first, last = driver.run(int(words[1]), threading.Event())
                print(f"sent {words[1]} {first} {last}", flush=True)
                continue
            if command == "stream":
                stop = threading.Event()
                streaming = threading.Thread(target=driver.run, args=(None, stop), daemon=True)
                streaming.start()
            print(setting(driver, words), flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        stop.set()
        parked.set()
        streaming.join()
        executor.shutdown(timeout_sec=1.0)
        # A spinning thread still inside rclpy's wait at interpreter exit aborts the process
        # (std::terminate), and an aborted driver lingers in the graph until its lease ends.
        spinner.join(timeout=5.0)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
