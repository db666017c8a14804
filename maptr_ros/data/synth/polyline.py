"""Polylines sampled by arc length: offsets, sub-ranges and local frames along a road.

Every road of the synthetic world is a centreline sampled about every metre; lanes, paint
and curbs are lateral offsets of it (positive to the left of the direction of travel).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Centerline:
    """A 2D polyline with its arc length, unit tangents and left normals per vertex.

    Attributes:
        pts: ``(N, 2)`` vertices, global metres.
        s: ``(N,)`` arc length at each vertex, starting at 0.
    """

    pts: np.ndarray
    s: np.ndarray

    @classmethod
    def from_points(cls, pts: np.ndarray) -> Centerline:
        """Build from vertices; consecutive duplicates are dropped."""
        pts = np.asarray(pts, dtype=np.float64)
        keep = np.ones(len(pts), dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6
        pts = pts[keep]
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        return cls(pts, np.concatenate([[0.0], np.cumsum(seg)]))

    @property
    def length(self) -> float:
        """Total arc length, metres."""
        return float(self.s[-1])

    @property
    def tangents(self) -> np.ndarray:
        """``(N, 2)`` unit tangents (central differences)."""
        d = np.gradient(self.pts, axis=0)
        return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)

    @property
    def normals(self) -> np.ndarray:
        """``(N, 2)`` unit normals pointing to the left of the direction of travel."""
        t = self.tangents
        return np.stack([-t[:, 1], t[:, 0]], axis=1)

    def point_at(self, s: float | np.ndarray, offset: float | np.ndarray = 0.0) -> np.ndarray:
        """Points ``(..., 2)`` at arc length ``s`` and lateral ``offset`` (left positive)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        x = np.interp(s, self.s, self.pts[:, 0])
        y = np.interp(s, self.s, self.pts[:, 1])
        t = self.tangent_at(s)
        n = np.stack([-t[..., 1], t[..., 0]], axis=-1)
        return np.stack([x, y], axis=-1) + n * np.asarray(offset)[..., None]

    def tangent_at(self, s: float | np.ndarray) -> np.ndarray:
        """Unit tangents ``(..., 2)`` at arc length ``s``."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        t = self.tangents
        tx = np.interp(s, self.s, t[:, 0])
        ty = np.interp(s, self.s, t[:, 1])
        out = np.stack([tx, ty], axis=-1)
        return out / np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-9)

    def offset_line(self, offset: float, s0: float = 0.0, s1: float | None = None) -> np.ndarray:
        """Vertices ``(K, 2)`` of the offset curve between arc lengths ``s0`` and ``s1``."""
        s1 = self.length if s1 is None else s1
        inner = self.s[(self.s > s0 + 1e-6) & (self.s < s1 - 1e-6)]
        ss = np.concatenate([[s0], inner, [s1]])
        return self.point_at(ss, np.full_like(ss, offset))

    def strip(
        self, left: float, right: float, s0: float = 0.0, s1: float | None = None
    ) -> np.ndarray:
        """Closed outline ``(K, 2)`` (no repeated vertex) between two lateral offsets."""
        a = self.offset_line(left, s0, s1)
        b = self.offset_line(right, s0, s1)
        return np.concatenate([b, a[::-1]])

    def heading_at(self, s: float) -> float:
        """Yaw of the tangent at ``s``, radians, counter-clockwise from the global x axis."""
        t = self.tangent_at(s)
        return float(np.arctan2(t[1], t[0]))


def arc_points(
    start: np.ndarray, heading: float, length: float, curvature: float, step: float = 1.0
) -> tuple[np.ndarray, float]:
    """Sample a straight piece (curvature 0) or a circular arc from a start pose.

    Returns the points ``(K, 2)`` after the start (the start itself excluded) and the end heading.
    """
    n = max(1, int(np.ceil(length / step)))
    u = np.linspace(0.0, length, n + 1)[1:]
    if abs(curvature) < 1e-9:
        pts = start + np.stack([np.cos(heading) * u, np.sin(heading) * u], axis=1)
        return pts, heading
    r = 1.0 / curvature
    ang = heading + u * curvature
    pts = start + r * np.stack(
        [np.sin(ang) - np.sin(heading), -np.cos(ang) + np.cos(heading)], axis=1
    )
    return pts, heading + length * curvature


def bezier(p0: np.ndarray, t0: np.ndarray, p1: np.ndarray, t1: np.ndarray, step: float = 0.5):
    """Cubic curve from ``p0`` (tangent ``t0``) to ``p1`` (tangent ``t1``), ``(K, 2)`` points."""
    d = float(np.linalg.norm(p1 - p0))
    c0 = p0 + t0 * d * 0.42
    c1 = p1 - t1 * d * 0.42
    n = max(4, int(np.ceil(d / step)))
    u = np.linspace(0.0, 1.0, n + 1)[:, None]
    return (1 - u) ** 3 * p0 + 3 * (1 - u) ** 2 * u * c0 + 3 * (1 - u) * u**2 * c1 + u**3 * p1
