"""Input subscriptions whose QoS follows what the publishers offer, as ``ros2 bag record`` does.

With ``input_qos: auto`` (the default) a camera topic is subscribed reliable when every
publisher of it offers reliable, best effort otherwise (a best-effort subscription matches
any publisher, a reliable one no best-effort publisher). With no publisher yet it starts
best effort. ``refresh`` re-reads the offers (the node calls it periodically) and
re-creates the subscription when publishers came or went and the answer changed. A fixed
``input_qos`` (``reliable``, ``best_effort``, or ``sensor_data``: best effort, the profile
of ``rclpy.qos.qos_profile_sensor_data``) overrides the matching.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

#: The values of the node's ``input_qos`` parameter.
INPUT_QOS_CHOICES = ("auto", "reliable", "best_effort", "sensor_data")
#: Keep-last depth of the input subscriptions: a second of a 10 Hz camera, so that a reliable
#: subscription rides out a busy moment of the node without its history overwriting images.
INPUT_DEPTH = 10


def reliability_for_offers(offered: Sequence[ReliabilityPolicy]) -> ReliabilityPolicy:
    """Reliable when there are publishers and all offer reliable, else best effort."""
    if offered and all(p == ReliabilityPolicy.RELIABLE for p in offered):
        return ReliabilityPolicy.RELIABLE
    return ReliabilityPolicy.BEST_EFFORT


def policy_name(policy: ReliabilityPolicy) -> str:
    """``reliable`` or ``best_effort``."""
    return "reliable" if policy == ReliabilityPolicy.RELIABLE else "best_effort"


class MatchedSubscription:
    """A subscription to ``topic`` with the reliability its publishers call for.

    Args:
        node: the node that owns it.
        msg_type: the message class.
        topic: the topic name.
        callback: the message callback.
        mode: one of ``INPUT_QOS_CHOICES``.
    """

    def __init__(
        self, node: Node, msg_type: type, topic: str, callback: Callable[[Any], None], mode: str
    ) -> None:
        if mode not in INPUT_QOS_CHOICES:
            msg = f"input_qos must be one of {', '.join(INPUT_QOS_CHOICES)}, not {mode!r}"
            raise ValueError(msg)
        self.node, self.msg_type, self.topic, self.callback = node, msg_type, topic, callback
        self.mode = mode
        self.reliability = self._wanted()
        self.subscription = self._subscribe()

    @property
    def reliability_name(self) -> str:
        """The current reliability, ``reliable`` or ``best_effort``."""
        return policy_name(self.reliability)

    def refresh(self) -> str | None:
        """Re-read the publishers' offers; re-subscribe if the answer changed. Returns a line
        for the log when it did, else None."""
        wanted = self._wanted()
        if wanted == self.reliability:
            return None
        self.node.destroy_subscription(self.subscription)
        self.reliability = wanted
        self.subscription = self._subscribe()
        offers = sorted({policy_name(p) for p in self._offers()}) or ["no publisher"]
        return (
            f"{self.topic}: publishers offer {' and '.join(offers)}, "
            f"subscribing {self.reliability_name}"
        )

    def close(self) -> None:
        """Destroy the subscription (the node stops taking this topic)."""
        self.node.destroy_subscription(self.subscription)

    def _offers(self) -> list[ReliabilityPolicy]:
        infos = self.node.get_publishers_info_by_topic(self.topic)
        return [info.qos_profile.reliability for info in infos]

    def _wanted(self) -> ReliabilityPolicy:
        if self.mode == "reliable":
            return ReliabilityPolicy.RELIABLE
        if self.mode in ("best_effort", "sensor_data"):
            return ReliabilityPolicy.BEST_EFFORT
        return reliability_for_offers(self._offers())

    def _subscribe(self) -> Any:
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=INPUT_DEPTH, reliability=self.reliability
        )
        return self.node.create_subscription(self.msg_type, self.topic, self.callback, qos)
