"""Things that stand on the ground: buildings, poles, trees and vehicles.

They are drawn as vertical prisms (a footprint polygon extruded between two heights); vehicles
move along their lanes, so their prisms are made per key frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Point, Polygon
from shapely.prepared import prep

from maptr_ros.data.synth.network import Network

_FACADES = (
    (190, 180, 160),
    (150, 145, 140),
    (160, 95, 75),
    (215, 210, 200),
    (120, 135, 150),
    (175, 165, 140),
    (95, 100, 110),
    (200, 190, 175),
    (135, 120, 105),
)
_CARS = (
    (30, 30, 32),
    (225, 225, 225),
    (150, 152, 155),
    (120, 20, 25),
    (25, 45, 95),
    (190, 190, 195),
    (60, 62, 66),
    (210, 200, 170),
    (40, 80, 60),
)


#: Vehicles closer than this (plus half their length) to the ego's origin are left out, metres.
EGO_CLEARANCE = 6.5


@dataclass(frozen=True)
class Prism:
    """A footprint ``(K, 2)`` (global metres, counter-clockwise) extruded from ``z0`` to ``z1``."""

    footprint: np.ndarray
    z0: float
    z1: float
    color: tuple[float, float, float]
    kind: str  # "building", "pole", "tree", "body", "cabin", "canopy"


@dataclass(frozen=True)
class Vehicle:
    """A vehicle in a lane: at time t it is at arc length ``s0 + speed * t`` of its road."""

    road: int
    offset: float
    s0: float
    speed: float
    length: float
    width: float
    height: float
    color: tuple[float, float, float]
    backwards: bool
    parked: bool = False

    def pose(self, net: Network, t: float) -> tuple[np.ndarray, float] | None:
        """Centre ``(2,)`` and yaw at time ``t``; None once it has left its road."""
        road = net.roads[self.road]
        s = self.s0 + self.speed * t
        lo, hi = road.start_trim - 2.0, road.line.length - road.end_trim + 2.0
        if not lo + self.length / 2 <= s <= hi - self.length / 2:
            return None
        yaw = road.line.heading_at(s) + (np.pi if self.backwards else 0.0)
        return road.line.point_at(s, self.offset), float(yaw)

    def clear_of_ego(self, center: np.ndarray, ego_xy: np.ndarray) -> bool:
        """False where the vehicle would be in the ego's own space (then it is left out)."""
        return float(np.linalg.norm(center - ego_xy)) >= EGO_CLEARANCE + self.length / 2

    def prisms(self, center: np.ndarray, yaw: float) -> list[Prism]:
        """Body and cabin prisms at a pose."""
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s], [s, c]])

        def rect(x0: float, x1: float, hw: float) -> np.ndarray:
            local = np.array([[x0, -hw], [x1, -hw], [x1, hw], [x0, hw]])
            return local @ rot.T + center

        half_l, half_w, h = self.length / 2, self.width / 2, self.height
        tall = h > 2.5
        body_top = h * (0.92 if tall else 0.55)
        cabin = rect(-half_l * 0.55, half_l * 0.35, half_w * 0.88)
        out = [
            Prism(
                rect(-half_l * 0.9, half_l * 0.9, half_w * 0.92),
                0.0,
                0.45,
                (22.0, 22.0, 24.0),
                "wheels",
            ),
            Prism(rect(-half_l, half_l, half_w), 0.3, body_top, self.color, "body"),
        ]
        if not tall:
            out.append(Prism(cabin, body_top, h, self.color, "cabin"))
        return out

    def footprint(self, center: np.ndarray, yaw: float) -> np.ndarray:
        """``(4, 2)`` ground footprint at a pose."""
        return self.prisms(center, yaw)[1].footprint


@dataclass(frozen=True)
class Props:
    """Static prisms (buildings, poles, trees) and the vehicles."""

    statics: list[Prism]
    vehicles: list[Vehicle]

    def vehicle_prisms(self, net: Network, t: float, ego_xy: np.ndarray) -> list[Prism]:
        """The prisms of every vehicle on its road at time ``t`` (seconds), global metres,
        leaving out those in the ego's own space (``Vehicle.clear_of_ego``): what the cameras
        and the LiDAR of a key frame see."""
        out: list[Prism] = []
        for veh in self.vehicles:
            at = veh.pose(net, t)
            if at is None:
                continue
            center, yaw = at
            if not veh.clear_of_ego(center, ego_xy):
                continue
            out.extend(veh.prisms(center, yaw))
        return out


def _box(center: np.ndarray, heading: float, along: float, across: float) -> np.ndarray:
    t = np.array([np.cos(heading), np.sin(heading)])
    n = np.array([-t[1], t[0]])
    corners = [(-1, -1), (1, -1), (1, 1), (-1, 1)]
    return np.array([center + a * t * along / 2 + b * n * across / 2 for a, b in corners])


def _ngon(center: np.ndarray, radius: float, k: int) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, k, endpoint=False)
    return center + radius * np.stack([np.cos(a), np.sin(a)], axis=1)


def build_props(
    rng: np.random.Generator,
    net: Network,
    surface: shapely.Geometry,
    sidewalk: shapely.Geometry,
    sidewalk_width: float,
    style: dict,
) -> Props:
    """Place buildings beyond the pavement, poles and trees on it, and vehicles in the lanes."""
    keep_out = prep(sidewalk.buffer(0.4))
    road_zone = prep(surface.buffer(0.4))
    statics: list[Prism] = []
    placed: list[Polygon] = []
    for road in net.roads:
        cl = road.line
        for side, curb in ((-1, road.right_width), (1, road.left_width)):
            s = float(rng.uniform(0, 10))
            while s < cl.length:
                front = float(rng.uniform(8.0, 40.0))
                depth = float(rng.uniform(8.0, 25.0))
                setback = float(rng.uniform(0.5, 4.0) + rng.exponential(4.0)) + sidewalk_width
                bay = max(
                    (b[3] for b in road.bays if b[0] == side and b[1] < s < b[2]), default=0.0
                )
                mid = min(s + front / 2, cl.length)
                h = cl.heading_at(mid)
                center = cl.point_at(mid, side * (curb + bay + setback + depth / 2))
                foot = _box(center, h, front, depth)
                poly = Polygon(foot)
                if not keep_out.intersects(poly) and not any(poly.intersects(p) for p in placed):
                    placed.append(poly)
                    height = float(rng.uniform(5.0, 12.0 + 45.0 * style["tall"]))
                    color = np.array(_FACADES[int(rng.integers(len(_FACADES)))]) * rng.uniform(
                        0.85, 1.1
                    )
                    statics.append(
                        Prism(foot, 0.0, height, tuple(float(v) for v in color), "building")
                    )
                s += front + float(rng.uniform(0.0, 12.0) if rng.random() < 0.6 else 0.5)
            s = float(rng.uniform(2, 20))
            while s < cl.length:
                off = side * (curb + min(0.6, sidewalk_width / 3))
                p = cl.point_at(s, off)
                if not road_zone.contains(Point(p)) and sidewalk.contains(Point(p)):
                    if rng.random() < 0.5:
                        statics.append(
                            Prism(
                                _ngon(p, 0.12, 6),
                                0.0,
                                float(rng.uniform(6.0, 9.0)),
                                (110.0, 112.0, 115.0),
                                "pole",
                            )
                        )
                    else:
                        statics.append(
                            Prism(_ngon(p, 0.15, 6), 0.0, 3.5, (85.0, 70.0, 55.0), "tree")
                        )
                        c = np.array([50.0, 85.0, 40.0]) * rng.uniform(0.7, 1.2)
                        r = float(rng.uniform(1.5, 3.0))
                        col = tuple(float(v) for v in c)
                        # A rounded crown: narrow, wide and narrow tiers (bottom tier last,
                        # so equal-distance sorting draws it over the others).
                        z1, z2 = 2.6 + 0.5 * r, 2.6 + 1.4 * r
                        statics += [
                            Prism(_ngon(p, 0.6 * r, 10), z2, z2 + 0.5 * r, col, "canopy"),
                            Prism(_ngon(p, r, 12), z1, z2, col, "canopy"),
                            Prism(_ngon(p, 0.75 * r, 10), 2.6, z1, col, "canopy"),
                        ]
                s += float(rng.uniform(12.0, 40.0))
    statics += _pedestrians(rng, net, sidewalk_width, road_zone)
    return Props(statics, _vehicles(rng, net, style["traffic"]))


def _pedestrians(
    rng: np.random.Generator, net: Network, sidewalk_width: float, road_zone
) -> list[Prism]:
    """People standing on the pavements (occluders without annotations)."""
    out = []
    for road in net.roads:
        for side, curb in ((-1, road.right_width), (1, road.left_width)):
            for _ in range(int(rng.poisson(road.line.length / 30.0))):
                s = float(rng.uniform(0, road.line.length))
                off = side * (curb + float(rng.uniform(0.4, max(0.5, sidewalk_width - 0.3))))
                p = road.line.point_at(s, off)
                if road_zone.contains(Point(p)):
                    continue
                h = float(rng.uniform(1.5, 1.9))
                color = tuple(float(v) for v in rng.uniform(25, 150, 3))
                foot = _box(p, road.line.heading_at(s) + rng.uniform(-1, 1), 0.45, 0.3)
                out.append(Prism(foot, 0.0, h, color, "person"))
    return out


def _vehicles(rng: np.random.Generator, net: Network, traffic: float) -> list[Vehicle]:
    out: list[Vehicle] = []
    fwd_side = 1 if net.drive_left else -1
    for road in net.roads:
        length = road.line.length
        for side in (-1, 1):
            for inner, outer in road.lane_offsets(side):
                n = int(rng.poisson(traffic * length / 45.0))
                for _ in range(n):
                    big = rng.random() < 0.12
                    dims = (
                        (rng.uniform(8.0, 12.0), 2.5, rng.uniform(2.8, 3.6))
                        if big
                        else (rng.uniform(3.9, 5.0), rng.uniform(1.7, 2.0), rng.uniform(1.4, 1.9))
                    )
                    speed = 0.0 if rng.random() < 0.2 else float(rng.uniform(3.0, 11.0))
                    backwards = side != fwd_side
                    out.append(
                        Vehicle(
                            road.index,
                            (inner + outer) / 2 + float(rng.uniform(-0.3, 0.3)),
                            float(rng.uniform(road.start_trim, length - road.end_trim)),
                            -speed if backwards else speed,
                            float(dims[0]),
                            float(dims[1]),
                            float(dims[2]),
                            tuple(float(v) for v in _CARS[int(rng.integers(len(_CARS)))]),
                            backwards,
                        )
                    )
        # Parked cars: in the bays, and along parking strips wide enough for a car.
        spots = []
        for side, b0, b1, depth in road.bays:
            curb = road.right_width if side < 0 else road.left_width
            spots += [(side * (curb + depth / 2), s) for s in np.arange(b0 + 3.5, b1 - 3.5, 6.0)]
        if road.shoulder >= 2.1:
            s0, s1 = road.paint_range()
            for side in (-1, 1):
                inner, outer = road.shoulder_offsets(side)
                spots += [((inner + outer) / 2, s) for s in np.arange(s0 + 6.0, s1 - 6.0, 7.0)]
        for off, s in spots:
            if rng.random() < 0.6 * min(traffic, 1.0):
                out.append(
                    Vehicle(
                        road.index,
                        float(off),
                        float(s + rng.uniform(-0.8, 0.8)),
                        0.0,
                        float(rng.uniform(3.9, 4.8)),
                        float(rng.uniform(1.7, 1.9)),
                        float(rng.uniform(1.4, 1.8)),
                        tuple(float(v) for v in _CARS[int(rng.integers(len(_CARS)))]),
                        rng.random() < 0.5,
                        parked=True,
                    )
                )
    return out
