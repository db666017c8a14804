"""The road network of one synthetic scene: roads (edges) meeting at junctions.

The network grows along the ego's route: a road, a junction (four-way or T), the road the
ego takes out of it, and so on; the junctions' other arms are side streets that end out of
sight. Every road has a lateral profile (lanes per direction and their widths, what separates
the directions, paint styles) and the things along it that the map expansion and the
renderer both use: pedestrian crossings, parking bays, medians.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import LineString, Point

from maptr_ros.data.synth.polyline import Centerline, arc_points

#: Straight length at both ends of a road that meets a junction, metres.
LEAD = 30.0


@dataclass
class Road:
    """One road between two junctions (or a junction and a dead end out of sight).

    Lateral offsets are left-positive relative to the direction of ``line``. The right half
    holds ``right`` lanes (widths from the centre outwards), the left half ``left`` lanes;
    ``half_median`` separates them (0: painted centre line).
    """

    index: int
    line: Centerline
    right: tuple[float, ...]
    left: tuple[float, ...]
    half_median: float
    center: str  # "single", "double", "dashed", "painted_median", "raised_median", "none"
    center_color: str  # "yellow" | "white"
    dash: tuple[float, float]  # lane-divider dash and gap lengths, metres
    paint_width: float
    edge_line: str  # "none" | "white" | "yellow"
    shoulder: float = 0.0  # width of a bike/parking strip along both curbs (0: none)
    nose_gaps: tuple[float, float] = (0.0, 0.0)  # painted stretch before a raised median starts
    start_trim: float = 0.0
    end_trim: float = 0.0
    start_junction: int | None = None
    end_junction: int | None = None
    crossings: list[tuple[float, float]] = field(default_factory=list)  # (s centre, width)
    bays: list[tuple[int, float, float, float]] = field(
        default_factory=list
    )  # side, s0, s1, depth

    @property
    def right_width(self) -> float:
        """Offset of the right curb from the centreline (positive number)."""
        return self.half_median + sum(self.right) + self.shoulder

    @property
    def left_width(self) -> float:
        """Offset of the left curb from the centreline."""
        return self.half_median + sum(self.left) + self.shoulder

    @property
    def half_width(self) -> float:
        """Largest distance of a curb from the centreline."""
        return max(self.right_width, self.left_width)

    def lane_offsets(self, side: int) -> list[tuple[float, float]]:
        """(inner, outer) offsets of the lanes of one half: ``side`` -1 right, +1 left."""
        widths = self.right if side < 0 else self.left
        out, acc = [], self.half_median
        for w in widths:
            out.append((side * acc, side * (acc + w)))
            acc += w
        return out

    def shoulder_offsets(self, side: int) -> tuple[float, float] | None:
        """(inner, outer) offsets of the shoulder strip of one half, None without one."""
        if self.shoulder <= 0:
            return None
        inner = self.half_median + sum(self.right if side < 0 else self.left)
        return side * inner, side * (inner + self.shoulder)

    def paint_range(self) -> tuple[float, float]:
        """Arc-length range in which lines are painted (between junction mouths)."""
        s0, s1 = self.start_trim + 0.5, self.line.length - self.end_trim - 0.5
        for sc, w in self.crossings:
            if sc - w / 2 < s0 + 2.0:
                s0 = max(s0, sc + w / 2 + 1.0)
            if sc + w / 2 > s1 - 2.0:
                s1 = min(s1, sc - w / 2 - 1.0)
        if self.start_junction is None:
            s0 = 0.0
        if self.end_junction is None:
            s1 = self.line.length
        return s0, s1

    def painted_intervals(self) -> list[tuple[float, float]]:
        """``paint_range`` split where mid-block crossings interrupt the lines."""
        s0, s1 = self.paint_range()
        cuts = sorted(
            (sc - w / 2 - 1.0, sc + w / 2 + 1.0)
            for sc, w in self.crossings
            if s0 < sc - w / 2 and sc + w / 2 < s1
        )
        out, cur = [], s0
        for a, b in cuts:
            if a - cur > 1.0:
                out.append((cur, a))
            cur = b
        if s1 - cur > 1.0:
            out.append((cur, s1))
        return out

    def median_intervals(self) -> list[tuple[float, float]]:
        """Arc-length ranges of the raised median (empty unless ``center`` is one)."""
        if self.center != "raised_median":
            return []
        s0, s1 = self.paint_range()
        out = []
        for a, b in self.painted_intervals():
            lo = a + (self.nose_gaps[0] if abs(a - s0) < 1e-6 else 0.0)
            hi = b - (self.nose_gaps[1] if abs(b - s1) < 1e-6 else 0.0)
            if hi - lo > 2 * self.half_median + 3.0:
                out.append((lo, hi))
        return out


@dataclass
class Junction:
    """Where roads meet. ``arms``: (road index, road starts here, outward heading)."""

    index: int
    center: np.ndarray
    arms: list[tuple[int, bool, float]]
    corner_radius: float
    radius: float = 0.0


@dataclass
class Network:
    """Roads, junctions, and the ego's route (road indices in driving order)."""

    roads: list[Road]
    junctions: list[Junction]
    route: list[int]
    drive_left: bool


def _profile(rng: np.random.Generator, drive_left: bool, major: bool) -> dict:
    """Random lateral profile of a road."""
    lanes = rng.choice([1, 2, 3], p=[0.05, 0.45, 0.5] if major else [0.3, 0.5, 0.2])
    lane_w = rng.uniform(3.0, 3.7)
    widths = tuple(float(lane_w + rng.uniform(-0.1, 0.1)) for _ in range(lanes))
    other = lanes if rng.random() < 0.8 else max(1, lanes - 1)
    widths_o = tuple(float(lane_w + rng.uniform(-0.1, 0.1)) for _ in range(other))
    if drive_left:
        center_color = "white"
        center = rng.choice(["dashed", "double", "single"], p=[0.5, 0.3, 0.2])
    else:
        center_color = "yellow" if rng.random() < 0.85 else "white"
        center = rng.choice(["double", "single", "dashed"], p=[0.6, 0.25, 0.15])
    half_median = 0.0
    if lanes >= 2 and rng.random() < 0.6:
        center = "raised_median" if rng.random() < 0.6 else "painted_median"
        half_median = float(
            rng.uniform(0.9, 2.5) if center == "raised_median" else rng.uniform(0.5, 1.2)
        )
    elif lanes == 1 and not major and rng.random() < 0.2:
        center = "none"  # a narrow street without a centre line
    dash_choices = [(3.0, 6.0), (3.0, 9.0), (2.0, 4.0), (1.5, 3.0), (4.5, 7.5)]
    dash = dash_choices[int(rng.integers(len(dash_choices)))]
    edge_line, shoulder = "none", 0.0
    if rng.random() < 0.55:
        shoulder = float(rng.uniform(1.5, 2.6))
    elif rng.random() < 0.5:
        edge_line = "yellow" if drive_left and rng.random() < 0.6 else "white"
    right, left = (widths_o, widths) if drive_left else (widths, widths_o)
    return {
        "right": right,
        "left": left,
        "half_median": half_median,
        "center": str(center),
        "center_color": center_color,
        "dash": dash,
        "paint_width": float(rng.uniform(0.1, 0.16)),
        "edge_line": edge_line,
        "shoulder": shoulder,
    }


def _road_points(
    rng: np.random.Generator, start: np.ndarray, heading: float, length: float, curvy: float
) -> np.ndarray:
    """Centreline from a start pose: straight leads at both ends, straights and arcs between."""
    pts = [start[None, :]]
    pos, h = start, heading
    p, h = arc_points(pos, h, LEAD, 0.0)
    pts.append(p)
    pos = p[-1]
    middle = max(0.0, length - 2 * LEAD)
    while middle > 1.0:
        piece = min(middle, float(rng.uniform(20.0, 70.0)))
        k = 0.0
        if rng.random() < curvy:
            radius = float(rng.uniform(45.0, 260.0))
            k = float(rng.choice([-1.0, 1.0])) / radius
            piece = min(piece, radius * np.deg2rad(rng.uniform(10.0, 50.0)))
            piece = max(piece, min(middle, 8.0))
        p, h = arc_points(pos, h, piece, k)
        pts.append(p)
        pos = p[-1]
        middle -= piece
    p, h = arc_points(pos, h, LEAD, 0.0)
    pts.append(p)
    return np.concatenate(pts)


def _clear_length(
    line: Centerline, half_width: float, skip: float, others: list[tuple[LineString, float]]
) -> float:
    """How far along ``line`` (past ``skip`` metres) the road stays clear of the others."""
    if line.length <= skip + 1.0:
        return line.length
    s = np.arange(skip, line.length, 2.0)
    pts = line.point_at(s)
    clear = line.length
    step = max(1, len(pts) // 80)
    for geom, hw in others:
        d = np.array([geom.distance(Point(p)) for p in pts[::step]])
        hit = np.nonzero(d < hw + half_width + 14.0)[0]
        if len(hit):
            clear = min(clear, float(s[hit[0] * step]))
    return clear


def build_network(rng: np.random.Generator, route_length: float, drive_left: bool) -> Network:
    """Grow a network along a route of at least ``route_length`` metres from the origin."""
    roads: list[Road] = []
    junctions: list[Junction] = []
    placed: list[tuple[LineString, float]] = []  # every road's centreline and half width
    heading = float(rng.uniform(-np.pi, np.pi))
    start = np.zeros(2)
    first_len = float(rng.uniform(100.0, 150.0))
    road = _add_road(
        roads,
        placed,
        _road_points(rng, start, heading, first_len, 0.5),
        _profile(rng, drive_left, True),
    )
    route = [road.index]
    total = road.line.length
    while total < route_length:
        if not _grow_junction(rng, road, roads, junctions, placed, route, drive_left):
            break
        road = roads[route[-1]]
        total += road.line.length
    _finish_junctions(roads, junctions)
    _place_crossings_and_bays(rng, roads, junctions)
    return Network(roads, junctions, route, drive_left)


def _add_road(
    roads: list[Road], placed: list[tuple[LineString, float]], pts: np.ndarray, prof: dict
) -> Road:
    """A new road along ``pts`` with the profile ``prof``, appended to ``roads``/``placed``."""
    road = Road(index=len(roads), line=Centerline.from_points(pts), **prof)
    roads.append(road)
    placed.append((LineString(road.line.pts), road.half_width))
    return road


def _grow_junction(
    rng: np.random.Generator,
    road: Road,
    roads: list[Road],
    junctions: list[Junction],
    placed: list[tuple[LineString, float]],
    route: list[int],
    drive_left: bool,
) -> bool:
    """A junction (four-way or tee) at the end of the route's last ``road``, with its arms;
    whether the route goes on through it (if not, a junction without arms is removed)."""
    end = road.line.pts[-1]
    h_in = road.line.heading_at(road.line.length)
    kind = "four" if rng.random() < 0.55 else "tee"
    rel = {"straight": 0.0, "left": np.pi / 2, "right": -np.pi / 2}
    names = list(rel) if kind == "four" else list(rng.choice(list(rel), 2, replace=False))
    arm_h = {
        n: h_in
        + rel[n]
        + np.deg2rad(rng.uniform(-8, 8) if n == "straight" else rng.uniform(-14, 14))
        for n in names
    }
    order = [n for n in ("straight", "left", "right") if n in names]
    probs = np.array([0.6 if n == "straight" else 0.2 for n in order])
    go = str(rng.choice(order, p=probs / probs.sum()))
    j = Junction(
        len(junctions),
        end.copy(),
        [(road.index, False, h_in + np.pi)],
        float(rng.uniform(3.0, 8.0)),
    )
    junctions.append(j)
    road.end_junction = j.index
    # Route continuation first, then the side streets (truncated or dropped if they collide).
    for n in [go] + [m for m in order if m != go]:
        if not _add_arm(rng, road, j, float(arm_h[n]), n == go, roads, placed, route, drive_left):
            break
    if roads[route[-1]].start_junction != j.index:
        # The route could not go on: it ends on this junction's incoming road.
        if len(j.arms) == 1:
            junctions.pop()
            road.end_junction = None
        return False
    return True


def _add_arm(
    rng: np.random.Generator,
    road: Road,
    j: Junction,
    heading: float,
    is_route: bool,
    roads: list[Road],
    placed: list[tuple[LineString, float]],
    route: list[int],
    drive_left: bool,
) -> bool:
    """A road leaving junction ``j`` (at the end of ``road``) towards ``heading``, cut short
    where it would collide with another road, or dropped if too little is left; False when
    the route's own arm is dropped (the junction then gets no further arms)."""
    end = road.line.pts[-1]
    length = float(rng.uniform(45.0, 100.0)) if is_route else float(rng.uniform(80.0, 150.0))
    prof = _profile(rng, drive_left, is_route or rng.random() < 0.6)
    pts = _road_points(rng, end, heading, length, 0.45 if is_route else 0.25)
    line = Centerline.from_points(pts)
    hw = prof["half_median"] + prof["shoulder"] + max(sum(prof["right"]), sum(prof["left"]))
    others = [p for i, p in enumerate(placed) if i != road.index]
    clear = _clear_length(line, hw, 45.0, others)
    if clear < line.length:
        keep = clear - 20.0
        if keep < 50.0:
            return not is_route
        pts = pts[line.s <= keep]
    new = _add_road(roads, placed, pts, prof)
    new.start_junction = j.index
    j.arms.append((new.index, True, heading))
    if is_route:
        route.append(new.index)
    return True


def _finish_junctions(roads: list[Road], junctions: list[Junction]) -> None:
    """Junction radii (where the roads' own surfaces end) from the arms' widths and angles."""
    for j in junctions:
        hw = max(roads[r].half_width for r, _, _ in j.arms)
        angles = np.sort(np.mod([a for _, _, a in j.arms], 2 * np.pi))
        gaps = np.diff(np.concatenate([angles, angles[:1] + 2 * np.pi]))
        min_gap = float(np.clip(gaps.min(), np.deg2rad(60), np.pi / 2))
        j.radius = (hw + j.corner_radius) / np.sin(min_gap) + 1.0
        for r, starts, _ in j.arms:
            if starts:
                roads[r].start_trim = j.radius
            else:
                roads[r].end_trim = j.radius


def _place_crossings_and_bays(
    rng: np.random.Generator, roads: list[Road], junctions: list[Junction]
) -> None:
    """Zebra crossings at junction mouths and mid-block; parking bays along the kerbs."""
    for road in roads:
        length = road.line.length
        for at_start, trim, jn in (
            (True, road.start_trim, road.start_junction),
            (False, road.end_trim, road.end_junction),
        ):
            if jn is None or rng.random() > 0.9:
                continue
            w = float(rng.uniform(3.0, 5.0))
            sc = trim + 0.8 + w / 2 if at_start else length - trim - 0.8 - w / 2
            road.crossings.append((sc, w))
        s0, s1 = road.paint_range()
        if s1 - s0 > 50.0 and rng.random() < 0.7:
            w = float(rng.uniform(3.0, 4.5))
            road.crossings.append((float(rng.uniform(s0 + 25.0, s1 - 25.0)), w))
        if road.center == "raised_median":
            gaps = [
                float(rng.uniform(6.0, 15.0)) if jn is not None and rng.random() < 0.6 else 0.0
                for jn in (road.start_junction, road.end_junction)
            ]
            road.nose_gaps = (gaps[0], gaps[1])
        s0, s1 = road.paint_range()
        for side in (-1, 1):
            if s1 - s0 < 50.0 or rng.random() > 0.3:
                continue
            a = float(rng.uniform(s0 + 8.0, s1 - 35.0))
            b = min(s1 - 8.0, a + float(rng.uniform(18.0, 45.0)))
            if any(a - 4 < sc + w / 2 and sc - w / 2 < b + 4 for sc, w in road.crossings):
                continue
            road.bays.append((side, a, b, float(rng.uniform(2.2, 2.6))))
