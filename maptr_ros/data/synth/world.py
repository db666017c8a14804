"""The synthetic world of one scene: road surface, paint, and the map truth, in global metres.

``build_world`` turns a ``Network`` into the polygons and lines that both the renderer draws
and the map expansion stores, so labels and pictures come from the same geometry.
``World.truth()`` is the generator's own ground truth: the nuScenes-format map read back
through ``nuscenes-devkit`` must give the same elements.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry import LineString, MultiPolygon, Polygon

from maptr_ros.data.synth.network import Network, Road, build_network
from maptr_ros.data.synth.paint import Divider, Paint, crossing_paint, other_paint, road_dividers
from maptr_ros.data.synth.props import Props, build_props

#: Simplification tolerance of stored geometry, metres (keeps the map small, well under 5 cm).
SIMPLIFY = 0.01


@dataclass(frozen=True)
class Crossing:
    """A pedestrian crossing: its ground-truth polygon, its paint, and its road."""

    polygon: Polygon
    paint: tuple[Paint, ...]
    road: int


@dataclass(frozen=True)
class Lane:
    """One lane: its road, lateral offsets (inner, outer; left positive) and polygon."""

    road: int
    inner: float
    outer: float
    polygon: Polygon


@dataclass(frozen=True)
class WorldTruth:
    """Map truth of a world in global metres.

    Attributes:
        dividers: (layer name, line) pairs, ``road_divider`` or ``lane_divider``.
        ped_crossings: crossing polygons.
        surface: union of all road polygons (the ``road_segment`` and ``lane`` layers).
    """

    dividers: list[tuple[str, LineString]]
    ped_crossings: list[Polygon]
    surface: shapely.Geometry

    @property
    def boundaries(self) -> list[LineString]:
        """Every ring (outer and holes) of the road surface as a closed line."""
        polys = list(getattr(self.surface, "geoms", [self.surface]))
        rings: list[LineString] = []
        for p in polys:
            rings.append(LineString(p.exterior.coords))
            rings.extend(LineString(r.coords) for r in p.interiors)
        return rings


@dataclass
class World:
    """Everything of one scene's world the map and the renderer need.

    Attributes:
        network: the roads, junctions and route.
        road_polygons: per road, its surface (``road_segment``, may have median holes).
        junction_polygons: per junction, its surface (``road_segment`` with is_intersection).
        lanes: every lane (the ``lane`` layer).
        medians: raised median islands.
        dividers, crossings, paint: paint with and without ground-truth vectors.
        surface: union of all road polygons; sidewalk: the band of pavement around it.
        props: buildings, poles, trees and vehicles.
        style: scene-wide look (colours, light).
    """

    network: Network
    road_polygons: list[Polygon]
    junction_polygons: list[Polygon]
    lanes: list[Lane]
    medians: list[Polygon]
    dividers: list[Divider]
    crossings: list[Crossing]
    paint: list[Paint]
    surface: shapely.Geometry
    sidewalk: shapely.Geometry
    sidewalk_width: float
    props: Props
    style: dict = field(default_factory=dict)

    def truth(self) -> WorldTruth:
        """The generator's map truth (what the map expansion encodes)."""
        return WorldTruth(
            dividers=[(d.layer, LineString(d.line)) for d in self.dividers],
            ped_crossings=[c.polygon for c in self.crossings],
            surface=self.surface,
        )


def _clean(poly: shapely.Geometry) -> Polygon:
    poly = shapely.make_valid(poly.simplify(SIMPLIFY))
    if isinstance(poly, Polygon):
        return poly
    parts = [g for g in getattr(poly, "geoms", []) if isinstance(g, Polygon)]
    return max(parts, key=lambda g: g.area)


def _road_polygon(road: Road) -> Polygon:
    cl = road.line
    s0 = max(0.0, road.start_trim - 0.5)
    s1 = min(cl.length, cl.length - road.end_trim + 0.5)
    poly: shapely.Geometry = Polygon(cl.strip(road.left_width, -road.right_width, s0, s1))
    for side, b0, b1, depth in road.bays:
        curb = road.right_width if side < 0 else road.left_width
        inner = cl.offset_line(side * (curb - 0.05), b0, b1)
        outer = cl.offset_line(side * (curb + depth), b0 + 2.5, b1 - 2.5)
        poly = poly.union(Polygon(np.concatenate([inner, outer[::-1]])))
    hm = road.half_median
    for a, b in road.median_intervals():
        median = LineString(cl.offset_line(0.0, a + hm + 0.5, b - hm - 0.5))
        poly = poly.difference(median.buffer(hm, quad_segs=8))
    return _clean(poly)


def _medians(road: Road) -> list[Polygon]:
    if road.center != "raised_median":
        return []
    hm, out = road.half_median, []
    for a, b in road.median_intervals():
        line = LineString(road.line.offset_line(0.0, a + hm + 0.5, b - hm - 0.5))
        out.append(_clean(line.buffer(hm - 0.02, quad_segs=8)))
    return out


def _junction_polygon(net: Network, j_index: int) -> Polygon:
    j = net.junctions[j_index]
    stubs = []
    for r, starts, _ in j.arms:
        road = net.roads[r]
        cl = road.line
        s0, s1 = (0.0, j.radius + 0.5) if starts else (cl.length - j.radius - 0.5, cl.length)
        stubs.append(Polygon(cl.strip(road.left_width, -road.right_width, s0, s1)))
    union = shapely.union_all(stubs)
    closed = union.buffer(j.corner_radius, quad_segs=16).buffer(-j.corner_radius, quad_segs=16)
    return _clean(closed.union(union))


def build_world(rng: np.random.Generator, route_length: float, drive_left: bool) -> World:
    """Generate a world whose route is at least ``route_length`` metres long (if it fits)."""
    net = build_network(rng, route_length, drive_left)
    road_polys = [_road_polygon(r) for r in net.roads]
    junction_polys = [_junction_polygon(net, j.index) for j in net.junctions]
    lanes: list[Lane] = []
    for r in net.roads:
        s0 = max(0.0, r.start_trim - 0.5)
        s1 = min(r.line.length, r.line.length - r.end_trim + 0.5)
        for side in (-1, 1):
            strip = r.shoulder_offsets(side)
            for inner, outer in r.lane_offsets(side) + ([strip] if strip else []):
                ring = r.line.strip(max(inner, outer), min(inner, outer), s0, s1)
                lanes.append(Lane(r.index, inner, outer, _clean(Polygon(ring))))
    medians = [m for r in net.roads for m in _medians(r)]
    dividers: list[Divider] = []
    crossings: list[Crossing] = []
    paint: list[Paint] = []
    for r in net.roads:
        dividers += [
            Divider(
                d.layer,
                np.asarray(LineString(d.line).simplify(SIMPLIFY).coords),
                d.style,
                d.color,
                d.segment_type,
                d.paint,
            )
            for d in road_dividers(r, rng, net.drive_left)
        ]
        for sc, w in r.crossings:
            poly = _clean(
                Polygon(r.line.strip(r.left_width, -r.right_width, sc - w / 2, sc + w / 2))
            )
            zebra = rng.random() < (0.5 if drive_left else 0.75)
            crossings.append(Crossing(poly, tuple(crossing_paint(r, sc, w, zebra)), r.index))
        paint += other_paint(r, rng, drive_left)
    surface = shapely.union_all(road_polys + junction_polys + [ln.polygon for ln in lanes])
    sidewalk_width = float(rng.uniform(2.0, 5.0))
    sidewalk = surface.buffer(sidewalk_width, quad_segs=4)
    style = _style(rng)
    props = build_props(rng, net, surface, sidewalk, sidewalk_width, style)
    return World(
        network=net,
        road_polygons=road_polys,
        junction_polygons=junction_polys,
        lanes=lanes,
        medians=medians,
        dividers=dividers,
        crossings=crossings,
        paint=paint,
        surface=surface if isinstance(surface, (Polygon, MultiPolygon)) else _clean(surface),
        sidewalk=sidewalk,
        sidewalk_width=sidewalk_width,
        props=props,
        style=style,
    )


def _style(rng: np.random.Generator) -> dict:
    """Scene-wide look: materials and how worn the paint is."""
    asphalt = float(rng.uniform(70, 120))
    return {
        "asphalt": (asphalt, asphalt * rng.uniform(0.98, 1.02), asphalt * rng.uniform(0.98, 1.05)),
        "sidewalk": tuple(
            float(v)
            for v in (
                rng.uniform(150, 190) * rng.uniform(0.93, 1.05, 3)
                if rng.random() < 0.8
                else rng.uniform(0.8, 1.0) * np.array([150.0, 95.0, 80.0])  # brick
            )
        ),
        "curb": tuple(float(v) for v in rng.uniform(165, 205) * np.ones(3)),
        "verge": (
            (float(rng.uniform(70, 100)), float(rng.uniform(95, 125)), float(rng.uniform(50, 70)))
            if rng.random() < 0.5
            else tuple(float(v) for v in rng.uniform(120, 160) * np.ones(3))
        ),
        "median": "grass" if rng.random() < 0.5 else "concrete",
        "wear": float(rng.uniform(0.0, 0.6)),
        "patches": int(rng.integers(5, 40)),
        "tall": float(rng.uniform(0.3, 1.0)),
        "traffic": float(rng.uniform(0.3, 1.6)),
    }
