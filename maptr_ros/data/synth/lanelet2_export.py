"""A synthetic world's map as a Lanelet2 map (OSM XML), tagged as ``maptr_ros.data.lanelet2_gt``'s
class table reads it.

* Every ring (outer and holes) of the road surface is a closed ``road_border`` line string:
  the generator's boundaries are the outline of the road surface.
* Every divider is a ``line_thin`` line string (subtype ``solid``, ``dashed`` or
  ``solid_solid`` for a double line; ``color`` white or yellow) and the left bound of a
  ``road`` lanelet whose right bound is a ``virtual`` line 3 m to its right. These lanelets
  carry the classes, not the lanes' topology.
* Every pedestrian crossing is an area of subtype ``crosswalk`` with its polygon as the
  outer bound (a closed ``virtual`` line string).

Points carry Autoware's ``local_x`` / ``local_y`` tags (the metric map frame) and the file's
latitudes and longitudes are the UTM projection about ``SYNTH_ORIGINS[location]``, so the map
loads with ``--origin`` and without.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from maptr_ros.data.synth.world import World

#: Latitude, longitude of the map frame's origin per location (near the real places).
SYNTH_ORIGINS: dict[str, tuple[float, float]] = {
    "boston-seaport": (42.3500, -71.0500),
    "singapore-onenorth": (1.2990, 103.7870),
    "singapore-hollandvillage": (1.3110, 103.7960),
    "singapore-queenstown": (1.2940, 103.8060),
}
#: Distance of a divider's lanelet's virtual right bound, metres.
LANELET_WIDTH = 3.0
_SUBTYPES = {"solid": "solid", "dashed": "dashed", "double": "solid_solid"}


def _right_of(line: np.ndarray, distance: float) -> np.ndarray:
    """Vertices ``(K, 2)`` moved ``distance`` to the right of the line's direction."""
    tangent = np.gradient(line, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    return line + distance * np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)


class _MapMaker:
    """Builds a ``lanelet2.core.LaneletMap`` from arrays in the map frame."""

    def __init__(self) -> None:
        from lanelet2.core import LaneletMap

        self.map = LaneletMap()

    def points(self, xy: np.ndarray) -> list:
        from lanelet2.core import Point3d, getId

        out = []
        for x, y in np.asarray(xy, dtype=np.float64)[:, :2]:
            p = Point3d(getId(), float(x), float(y), 0.0)
            p.attributes["local_x"] = f"{x:.6f}"
            p.attributes["local_y"] = f"{y:.6f}"
            out.append(p)
        return out

    def line(self, xy: np.ndarray, tags: dict[str, str], closed: bool = False) -> object:
        from lanelet2.core import AttributeMap, LineString3d, getId

        xy = np.asarray(xy, dtype=np.float64)
        if closed and np.allclose(xy[0], xy[-1]):
            xy = xy[:-1]
        pts = self.points(xy)
        if closed:
            pts.append(pts[0])  # the same point closes the ring
        return LineString3d(getId(), pts, AttributeMap(tags))

    def add_world(self, world: World, offset: np.ndarray) -> None:
        from lanelet2.core import Area, AttributeMap, Lanelet, getId

        offset = np.asarray(offset, dtype=np.float64)
        surface = list(getattr(world.surface, "geoms", [world.surface]))
        for poly in surface:
            for ring in (poly.exterior, *poly.interiors):
                xy = np.asarray(ring.coords) + offset
                self.map.add(self.line(xy, {"type": "road_border"}, closed=True))
        for d in world.dividers:
            xy = np.asarray(d.line)[:, :2] + offset
            tags = {"type": "line_thin", "subtype": _SUBTYPES[d.style], "color": d.color}
            left = self.line(xy, tags)
            right = self.line(_right_of(xy, LANELET_WIDTH), {"type": "virtual"})
            lanelet_tags = {"type": "lanelet", "subtype": "road", "location": "urban"}
            self.map.add(Lanelet(getId(), left, right, AttributeMap(lanelet_tags)))
        for c in world.crossings:
            ring = self.line(np.asarray(c.polygon.exterior.coords) + offset, {"type": "virtual"},
                             closed=True)  # fmt: skip
            tags = {"type": "multipolygon", "subtype": "crosswalk"}
            self.map.add(Area(getId(), [ring], [], AttributeMap(tags)))


def write_lanelet2_map(
    path: str | Path, worlds: list[tuple[World, np.ndarray]], origin: tuple[float, float]
) -> Path:
    """Write worlds (each moved by its offset, metres) as one Lanelet2 OSM file, its
    latitudes and longitudes the UTM projection about ``origin`` (lat, lon)."""
    import lanelet2.io
    from lanelet2.projection import UtmProjector

    maker = _MapMaker()
    for world, offset in worlds:
        maker.add_world(world, offset)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lanelet2.io.write(str(path), maker.map, UtmProjector(lanelet2.io.Origin(*origin)))
    return path
