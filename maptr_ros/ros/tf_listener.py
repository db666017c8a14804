"""Listening to TF for the node: ``tf2_ros`` where it is importable, else our own buffer.

Both give the same ``TransformLookup`` interface: ``lookup(target, source, stamp_ns,
timeout_s) -> Transform`` raising ``TransformError``. On a ROS 2 install ``tf2_ros``'s
``Buffer`` and ``TransformListener`` do the work; on the PyPI wheels (no ``tf2_ros``) the node
subscribes to ``/tf`` and ``/tf_static`` itself, with the QoS tf2 uses, and feeds a
``maptr_ros.ros.tf_buffer.TransformBuffer``.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time

from maptr_ros.frames import make_transform, quaternion_to_matrix
from maptr_ros.ros.tf_buffer import Transform, TransformBuffer, TransformError
from maptr_ros.ros.topics import TF_STATIC_TOPIC, TF_TOPIC

#: tf2's listener QoS: reliable, 100 deep; the static topic is latched (transient local).
TF_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
TF_STATIC_QOS = QoSProfile(
    depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)


class TransformLookup(Protocol):
    """What the node needs of TF."""

    backend: str

    def lookup(
        self, target: str, source: str, stamp_ns: int | None = None, timeout_s: float = 0.0
    ) -> Transform:
        """``T_target_from_source`` at ``stamp_ns`` (None: the newest); TransformError."""
        ...

    def close(self) -> None:
        """Stop listening (destroy the subscriptions)."""
        ...


class OwnTfListener:
    """``/tf`` and ``/tf_static`` into a ``TransformBuffer`` through the node's subscriptions."""

    backend = "maptr_ros buffer (no tf2_ros)"

    def __init__(self, node: Node) -> None:
        self.buffer = TransformBuffer()
        from tf2_msgs.msg import TFMessage

        self._node = node
        self._subscriptions = [
            node.create_subscription(TFMessage, TF_TOPIC, self.buffer.add, TF_QOS),
            node.create_subscription(
                TFMessage,
                TF_STATIC_TOPIC,
                lambda m: self.buffer.add(m, static=True),
                TF_STATIC_QOS,
            ),
        ]

    def lookup(
        self, target: str, source: str, stamp_ns: int | None = None, timeout_s: float = 0.0
    ) -> Transform:
        """See ``TransformBuffer.lookup``."""
        return self.buffer.lookup(target, source, stamp_ns, timeout_s)

    def close(self) -> None:
        """Destroy the ``/tf`` and ``/tf_static`` subscriptions."""
        for subscription in self._subscriptions:
            self._node.destroy_subscription(subscription)
        self._subscriptions = []


class Tf2RosListener:
    """``tf2_ros.Buffer`` with a ``TransformListener`` on the node."""

    backend = "tf2_ros"

    def __init__(self, node: Node, tf2_ros: object) -> None:
        self._tf2 = tf2_ros
        self.buffer = tf2_ros.Buffer()  # type: ignore[attr-defined]
        self.listener = tf2_ros.TransformListener(self.buffer, node)  # type: ignore[attr-defined]

    def close(self) -> None:
        """Unregister the listener (its subscriptions)."""
        self.listener.unregister()

    def lookup(
        self, target: str, source: str, stamp_ns: int | None = None, timeout_s: float = 0.0
    ) -> Transform:
        """``T_target_from_source``; waits for a stamp not yet received, never for an unknown
        frame (as ``TransformBuffer.lookup`` does)."""
        tf2 = self._tf2
        when = Time() if stamp_ns is None else Time(nanoseconds=int(stamp_ns))
        try:
            if timeout_s > 0 and not self.buffer.can_transform(target, source, Time()):
                timeout_s = 0.0  # frames not connected yet: no point in waiting
            stamped = self.buffer.lookup_transform(
                target, source, when, timeout=Duration(seconds=timeout_s)
            )
        except tf2.LookupException as exc:  # type: ignore[attr-defined]
            raise TransformError("unknown_frame", str(exc)) from None
        except tf2.ConnectivityException as exc:  # type: ignore[attr-defined]
            raise TransformError("not_connected", str(exc)) from None
        except tf2.ExtrapolationException as exc:  # type: ignore[attr-defined]
            raise TransformError("extrapolation", str(exc)) from None
        except tf2.TransformException as exc:  # type: ignore[attr-defined]
            raise TransformError("lookup_failed", str(exc)) from None
        t, q = stamped.transform.translation, stamped.transform.rotation
        rotation = np.array([q.w, q.x, q.y, q.z], dtype=np.float64)
        matrix = make_transform(quaternion_to_matrix(rotation), [t.x, t.y, t.z])
        return Transform(matrix, rotation)


def tf_listener(node: Node) -> TransformLookup:
    """A TF listener on ``node``: ``tf2_ros`` where it is importable, else our own buffer."""
    try:
        import tf2_ros
    except ImportError:
        return OwnTfListener(node)
    return Tf2RosListener(node, tf2_ros)
