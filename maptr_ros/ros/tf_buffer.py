"""A small TF buffer of the project's own, for installs without ``tf2_ros`` (the PyPI wheels).

It keeps what ``/tf_static`` and ``/tf`` carry (``tf2_msgs/TFMessage``), one parent per
frame, and answers ``lookup(target, source, stamp)``: the transform that takes points from
``source`` to ``target`` (``T_target_from_source``), chained through the tree, each
dynamic edge interpolated at the stamp (translation linearly, rotation by slerp) and never
extrapolated, as tf2 does. Message types only, no rclpy: the node feeds it from its
subscriptions, the bag tools from a bag.
"""

from __future__ import annotations

import threading
import time
from bisect import bisect_left
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from maptr_ros.errors import MaptrError
from maptr_ros.frames import make_transform, quaternion_to_matrix

#: How much history of every dynamic edge is kept, seconds (tf2's default is 10 s too).
CACHE_SECONDS = 10.0
_MAX_DEPTH = 100


class TransformError(MaptrError, LookupError):
    """A transform that cannot be given; ``kind`` is ``unknown_frame``, ``not_connected``,
    ``extrapolation`` (or, from tf2_ros, ``lookup_failed``)."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class Transform:
    """A looked-up transform.

    Attributes:
        matrix: ``(4, 4)`` ``T_target_from_source``.
        rotation_wxyz: ``(4,)`` its rotation as a quaternion (w, x, y, z), with the sign the
            source messages gave it (for a single edge at one of its stamps: exactly theirs).
    """

    matrix: np.ndarray
    rotation_wxyz: np.ndarray


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of quaternions (w, x, y, z): the rotation b, then a."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _conjugate(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    """Spherical interpolation from ``q0`` (t = 0) to ``q1`` (t = 1) along the shorter arc,
    in ``q0``'s hemisphere (w, x, y, z)."""
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 0.9995:  # nearly equal: linear, then normalised
        q = q0 + t * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1 - t) * theta) * q0 + np.sin(t * theta) * q1) / np.sin(theta)


@dataclass
class _Edge:
    """One frame's transform to its parent: samples in stamp order, or one static sample."""

    parent: str
    static: bool
    cache_ns: float = CACHE_SECONDS * 1e9
    stamps: list[int] = field(default_factory=list)
    translations: list[np.ndarray] = field(default_factory=list)
    rotations: list[np.ndarray] = field(default_factory=list)

    def add(self, stamp_ns: int, translation: np.ndarray, rotation: np.ndarray) -> None:
        if self.static:
            self.stamps, self.translations, self.rotations = [stamp_ns], [translation], [rotation]
            return
        cache_ns = self.cache_ns
        if self.stamps and stamp_ns < self.stamps[-1] - cache_ns:
            self.stamps, self.translations, self.rotations = [], [], []  # time jumped back
        index = bisect_left(self.stamps, stamp_ns)
        if index < len(self.stamps) and self.stamps[index] == stamp_ns:
            self.translations[index], self.rotations[index] = translation, rotation
        else:
            self.stamps.insert(index, stamp_ns)
            self.translations.insert(index, translation)
            self.rotations.insert(index, rotation)
        drop = bisect_left(self.stamps, self.stamps[-1] - cache_ns)
        if drop:
            del self.stamps[:drop], self.translations[:drop], self.rotations[:drop]

    def at(self, stamp_ns: int | None, child: str) -> tuple[np.ndarray, np.ndarray]:
        """(translation (3,), rotation wxyz (4,)) of ``T_parent_from_child`` at a stamp."""
        if self.static or stamp_ns is None:
            return self.translations[-1], self.rotations[-1]
        first, last = self.stamps[0], self.stamps[-1]
        if not first <= stamp_ns <= last:
            when = "before the oldest" if stamp_ns < first else "after the newest"
            msg = (
                f"{child} -> {self.parent} at {stamp_ns * 1e-9:.3f} s is {when} transform "
                f"({first * 1e-9:.3f} .. {last * 1e-9:.3f} s)"
            )
            raise TransformError("extrapolation", msg)
        index = bisect_left(self.stamps, stamp_ns)
        if self.stamps[index] == stamp_ns:
            return self.translations[index], self.rotations[index]
        t0, t1 = self.stamps[index - 1], self.stamps[index]
        w = (stamp_ns - t0) / (t1 - t0)
        translation = (1 - w) * self.translations[index - 1] + w * self.translations[index]
        return translation, slerp(self.rotations[index - 1], self.rotations[index], w)


class TransformBuffer:
    """Transforms from ``tf2_msgs/TFMessage`` s, looked up by frame names (thread-safe).

    ``cache_seconds``: how much history of every dynamic edge is kept (``math.inf``: all of
    it, for looking up anywhere in a whole recording).
    """

    def __init__(self, cache_seconds: float = CACHE_SECONDS) -> None:
        self._cache_ns = float(cache_seconds) * 1e9
        self._edges: dict[str, _Edge] = {}
        self._cond = threading.Condition()

    def add(self, msg: object, static: bool = False) -> None:
        """Take every ``TransformStamped`` of a ``TFMessage`` (``static`` for ``/tf_static``)."""
        self.add_transforms(msg.transforms, static)  # type: ignore[attr-defined]

    def add_transforms(self, transforms: Iterable[object], static: bool = False) -> None:
        """Take ``geometry_msgs/TransformStamped`` s."""
        with self._cond:
            for tf in transforms:
                header, child = tf.header, str(tf.child_frame_id)  # type: ignore[attr-defined]
                t, q = tf.transform.translation, tf.transform.rotation  # type: ignore[attr-defined]
                rotation = np.array([q.w, q.x, q.y, q.z], dtype=np.float64)
                norm = np.linalg.norm(rotation)
                if not child or not header.frame_id or not np.isfinite(norm) or norm < 1e-6:
                    continue  # a malformed transform: tf2 rejects it too
                stamp_ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
                edge = self._edges.get(child)
                if edge is None or edge.static != static or edge.parent != header.frame_id:
                    edge = self._edges[child] = _Edge(str(header.frame_id), static, self._cache_ns)
                edge.add(stamp_ns, np.array([t.x, t.y, t.z], dtype=np.float64), rotation / norm)
            self._cond.notify_all()

    def frames(self) -> set[str]:
        """Every frame the buffer knows (children and parents)."""
        with self._cond:
            return set(self._edges) | {e.parent for e in self._edges.values()}

    def lookup(
        self, target: str, source: str, stamp_ns: int | None = None, timeout_s: float = 0.0
    ) -> Transform:
        """``T_target_from_source`` at ``stamp_ns`` (None: the newest of every edge).

        With a ``timeout_s``, a stamp newer than the transforms received so far is waited
        for (up to that long); an unknown frame is not. Raises TransformError.
        """
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                try:
                    return self._lookup(target, source, stamp_ns)
                except TransformError as exc:
                    remaining = deadline - time.monotonic()
                    if (
                        exc.kind != "extrapolation"
                        or remaining <= 0
                        or not self._future(target, source, stamp_ns)
                    ):
                        raise
                    self._cond.wait(remaining)

    def _chain(self, frame: str) -> list[str]:
        """``frame`` and its ancestors up to the root."""
        chain = [frame]
        while chain[-1] in self._edges and len(chain) < _MAX_DEPTH:
            chain.append(self._edges[chain[-1]].parent)
        return chain

    def _future(self, target: str, source: str, stamp_ns: int | None) -> bool:
        """Whether some edge between the frames ends before ``stamp_ns`` (worth waiting)."""
        if stamp_ns is None:
            return False
        frames = set(self._chain(target)) | set(self._chain(source))
        return any(
            not e.static and e.stamps and e.stamps[-1] < stamp_ns
            for name, e in self._edges.items()
            if name in frames
        )

    def _lookup(self, target: str, source: str, stamp_ns: int | None) -> Transform:
        known = set(self._edges) | {e.parent for e in self._edges.values()}
        for frame in (target, source):
            if frame not in known:
                names = sorted(known)
                listed = ", ".join(names[:8]) + (
                    f" and {len(names) - 8} more" if names[8:] else ""
                )
                msg = f"frame {frame!r} is not in TF (known: {listed or 'none'})"
                raise TransformError("unknown_frame", msg)
        source_chain, target_chain = self._chain(source), self._chain(target)
        common = next((f for f in source_chain if f in set(target_chain)), None)
        if common is None:
            msg = f"frames {source!r} and {target!r} are not connected in TF"
            raise TransformError("not_connected", msg)
        T_common_from_source, q_common_from_source = self._to_ancestor(
            source_chain, common, stamp_ns
        )
        T_common_from_target, q_common_from_target = self._to_ancestor(
            target_chain, common, stamp_ns
        )
        matrix = np.linalg.solve(T_common_from_target, T_common_from_source)
        rotation = quaternion_multiply(_conjugate(q_common_from_target), q_common_from_source)
        return Transform(matrix, rotation)

    def _to_ancestor(
        self, chain: list[str], ancestor: str, stamp_ns: int | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``T_ancestor_from_frame`` and its quaternion, for ``frame = chain[0]``."""
        T = np.eye(4)
        q = np.array([1.0, 0.0, 0.0, 0.0])
        for child in chain[: chain.index(ancestor)]:
            translation, rotation = self._edges[child].at(stamp_ns, child)
            T = make_transform(quaternion_to_matrix(rotation), translation) @ T
            q = quaternion_multiply(rotation, q)
        return T, q
