"""MapTR's classes from a Lanelet2 map: one table of tag rules, and the map-expansion layers
the nuScenes extraction (``maptr_ros.data.map_gt``) takes them from.

The table (``DEFAULT_CLASS_TABLE``; a ``--classes`` YAML file overrides it class by class):

============  ==================================================================================
class         Lanelet2 primitives
============  ==================================================================================
divider       line strings of type ``line_thin`` or ``line_thick`` (any subtype: ``solid``,
              ``dashed``, ``solid_solid``, ...) that bound a road lanelet (subtype ``road``,
              none, ``highway``, ``play_street``, ``emergency_lane`` or ``bus_lane``)
ped_crossing  lanelets and areas of subtype ``crosswalk`` (their outlines)
boundary      line strings of type ``road_border`` or ``curbstone`` (any subtype)
============  ==================================================================================

A primitive goes to the first class, in that order, whose rule it meets. The YAML file::

    divider:
      line_types: [line_thin, line_thick]     # line strings of these types ...
      line_subtypes: []                       # ... and these subtypes (empty: any)
      bounding_lanelets: [road, highway]      # ... that bound a lanelet of these subtypes
    ped_crossing:                             # (absent or empty: no condition)
      lanelets: [crosswalk]                   # lanelets of these subtypes (their outlines)
      areas: [crosswalk]                      # areas of these subtypes
    boundary:
      line_types: [road_border, curbstone]

A class the file leaves out keeps its default; a class given as ``{}`` takes nothing.

The extraction is the nuScenes one (60 x 30 m patch, clipping, merged and oriented rings):
divider lines go to the ``lane_divider`` layer, crossing outlines to ``ped_crossing``, and
boundaries to ``boundary_line`` (lines, clipped like the nuScenes road outlines) or, for
lanelets and areas a table maps to ``boundary``, to ``road_segment`` (the outline of their
union, as nuScenes makes its boundaries). ``write_map_expansion`` writes those layers as a
map expansion file, which every tool that reads a nuScenes-format dataset reads unchanged.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import shapely
import yaml
from shapely.geometry import LineString, Polygon

from maptr_ros.classes import CLASS_NAMES
from maptr_ros.data.lanelet2_map import Lanelet2Map, Lanelet2MapError
from maptr_ros.data.map_gt import LayerGeometry, MapLayers

#: Lanelet subtypes that are roads for vehicles ("" is a lanelet without a subtype).
ROAD_SUBTYPES: tuple[str, ...] = (
    "road",
    "",
    "highway",
    "play_street",
    "emergency_lane",
    "bus_lane",
)


@dataclass(frozen=True)
class ClassRule:
    """Which Lanelet2 primitives a class takes (see the module docstring)."""

    line_types: tuple[str, ...] = ()
    line_subtypes: tuple[str, ...] = ()
    bounding_lanelets: tuple[str, ...] = ()
    lanelets: tuple[str, ...] = ()
    areas: tuple[str, ...] = ()

    def takes_line(self, tags: dict[str, str], bounds: set[str]) -> bool:
        """Whether a line string with ``tags``, bounding lanelets of subtypes ``bounds``,
        belongs to the class."""
        if tags.get("type", "") not in self.line_types:
            return False
        if self.line_subtypes and tags.get("subtype", "") not in self.line_subtypes:
            return False
        return not self.bounding_lanelets or bool(bounds & set(self.bounding_lanelets))


DEFAULT_CLASS_TABLE: dict[str, ClassRule] = {
    "divider": ClassRule(line_types=("line_thin", "line_thick"), bounding_lanelets=ROAD_SUBTYPES),
    "ped_crossing": ClassRule(lanelets=("crosswalk",), areas=("crosswalk",)),
    "boundary": ClassRule(line_types=("road_border", "curbstone")),
}


def load_class_table(path: str | Path | None) -> dict[str, ClassRule]:
    """``DEFAULT_CLASS_TABLE`` with the classes a YAML file gives replaced (None: the default).

    Raises Lanelet2MapError for an unreadable file, an unknown class or key, a value that is
    not a list of strings, or a divider rule with polygons (dividers are lines).
    """
    table = dict(DEFAULT_CLASS_TABLE)
    if path is None:
        return table
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        msg = f"class table {path} cannot be read: {exc}"
        raise Lanelet2MapError(msg) from None
    if not isinstance(data, dict):
        msg = f"class table {path}: expected a mapping of class names to rules"
        raise Lanelet2MapError(msg)
    keys = [f.name for f in fields(ClassRule)]
    for name, given in data.items():
        if name not in CLASS_NAMES:
            msg = f"class table {path}: unknown class {name!r}; expected {', '.join(CLASS_NAMES)}"
            raise Lanelet2MapError(msg)
        rule = given or {}
        if not isinstance(rule, dict) or set(rule) - set(keys):
            msg = f"class table {path}: {name} takes the keys {', '.join(keys)}"
            raise Lanelet2MapError(msg)
        values = {}
        for key, value in rule.items():
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                msg = f"class table {path}: {name}.{key} must be a list of strings"
                raise Lanelet2MapError(msg)
            values[key] = tuple(value)
        table[name] = ClassRule(**values)
        if name == "divider" and (table[name].lanelets or table[name].areas):
            msg = f"class table {path}: divider takes line strings only (line_types)"
            raise Lanelet2MapError(msg)
        if name == "ped_crossing" and table[name].line_types:
            msg = f"class table {path}: ped_crossing takes lanelets and areas only"
            raise Lanelet2MapError(msg)
    return table


@dataclass(frozen=True)
class Lanelet2Elements:
    """The map's elements by class, in the metric map frame (metres)."""

    dividers: tuple[LineString, ...]
    crossings: tuple[Polygon, ...]
    boundary_lines: tuple[LineString, ...]
    boundary_polygons: tuple[Polygon, ...]

    @property
    def counts(self) -> dict[str, int]:
        """How many primitives each class took."""
        return {
            "divider": len(self.dividers),
            "ped_crossing": len(self.crossings),
            "boundary": len(self.boundary_lines) + len(self.boundary_polygons),
        }

    def layers(self) -> dict[str, list[shapely.Geometry]]:
        """The map-expansion layers of ``map_gt`` they fill."""
        return {
            "lane_divider": list(self.dividers),
            "ped_crossing": list(self.crossings),
            "boundary_line": list(self.boundary_lines),
            "road_segment": list(self.boundary_polygons),
        }

    def bounds(self) -> tuple[float, float, float, float] | None:
        """``(min_x, min_y, max_x, max_y)`` of every element, or None when there is none."""
        geoms = [g for layer in self.layers().values() for g in layer]
        return tuple(shapely.total_bounds(np.asarray(geoms, dtype=object))) if geoms else None


def _polygon(ring: np.ndarray, holes: tuple[np.ndarray, ...] = ()) -> Polygon | None:
    if len(ring) < 4:
        return None
    poly = shapely.make_valid(Polygon(ring, list(holes)))
    parts = [g for g in shapely.get_parts(poly) if isinstance(g, Polygon) and g.area > 0]
    return max(parts, key=lambda g: g.area) if parts else None


def select_elements(lmap: Lanelet2Map, table: dict[str, ClassRule]) -> Lanelet2Elements:
    """The primitives of ``lmap`` each class of ``table`` takes, as shapely geometries."""
    bounds: dict[int, set[str]] = {}
    for ll in lmap.lanelets:
        for side in (ll.left, ll.right):
            bounds.setdefault(side, set()).add(ll.tags.get("subtype", ""))
    out: dict[str, list] = {"divider": [], "ped_crossing": [], "b_lines": [], "b_polys": []}
    for line in lmap.lines:
        if len(line.xy) < 2:
            continue
        for name in CLASS_NAMES:
            if table[name].takes_line(line.tags, bounds.get(line.id, set())):
                out["b_lines" if name == "boundary" else name].append(LineString(line.xy))
                break
    polygons = [(ll.tags, ll.outline, (), "lanelets") for ll in lmap.lanelets]
    polygons += [(ar.tags, ar.outer, ar.holes, "areas") for ar in lmap.areas]
    for tags, outer, holes, kind in polygons:
        for name in CLASS_NAMES:
            if tags.get("subtype", "") in getattr(table[name], kind):
                poly = _polygon(outer, holes)
                if poly is not None:
                    out["b_polys" if name == "boundary" else name].append(poly)
                break
    return Lanelet2Elements(
        tuple(out["divider"]), tuple(out["ped_crossing"]), tuple(out["b_lines"]),
        tuple(out["b_polys"]),
    )  # fmt: skip


def map_layers(elements: Lanelet2Elements, location: str) -> MapLayers:
    """The elements as the ``MapLayers`` the nuScenes extraction reads (every layer present)."""
    names = ("road_divider", "lane_divider", "ped_crossing", "road_segment", "lane")
    layers = {name: LayerGeometry.from_geoms([]) for name in (*names, "boundary_line")}
    for name, geoms in elements.layers().items():
        layers[name] = LayerGeometry.from_geoms(geoms)
    return MapLayers(location, layers)


def write_map_expansion(path: str | Path, elements: Lanelet2Elements) -> None:
    """Write the elements as a map expansion file (``node``, ``line``, ``polygon`` and the
    layers ``lane_divider``, ``ped_crossing``, ``road_segment``, ``boundary_line``)."""
    obj: dict[str, list] = {"node": [], "line": [], "polygon": []}
    counter = iter(range(1 << 62))

    def token(kind: str) -> str:
        return f"{kind}-{next(counter):08d}"

    def nodes(coords: np.ndarray) -> list[str]:
        out = []
        for x, y in np.asarray(coords)[:, :2]:
            out.append(token("node"))
            obj["node"].append({"token": out[-1], "x": float(x), "y": float(y)})
        return out

    def line(geom: LineString) -> str:
        obj["line"].append({"token": token("line"), "node_tokens": nodes(geom.coords)})
        return obj["line"][-1]["token"]

    def polygon(geom: Polygon) -> str:
        rec = {
            "token": token("polygon"),
            "exterior_node_tokens": nodes(np.asarray(geom.exterior.coords)[:-1]),
            "holes": [{"node_tokens": nodes(np.asarray(r.coords)[:-1])} for r in geom.interiors],
        }
        obj["polygon"].append(rec)
        return rec["token"]

    for name, geoms in elements.layers().items():
        if name in ("lane_divider", "boundary_line"):
            obj[name] = [{"token": token(name), "line_token": line(g)} for g in geoms]
        else:
            obj[name] = [{"token": token(name), "polygon_token": polygon(g)} for g in geoms]
    for name in ("road_divider", "lane", "drivable_area"):
        obj[name] = []
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        json.dump({"version": "1.3", **obj}, f, separators=(",", ":"))
