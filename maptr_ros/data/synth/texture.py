"""Top-down ground textures around the ego, rasterised from the world's polygons.

The ground is drawn at three resolutions (fine near the ego, coarse far away) into images
whose axes are the global ones: texel ``(col, row)`` is the point
``(x_left + col * res, y_top - row * res)``. Noise comes from small tiles sampled at global
coordinates, so the asphalt, wear and patches stay put as the ego moves.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from maptr_ros.data.synth.paint import WHITE
from maptr_ros.data.synth.world import World

#: (metres per texel at full image scale, half size of the window in metres) per level.
LEVELS: tuple[tuple[float, float], ...] = ((0.03, 13.5), (0.08, 41.0), (0.4, 205.0))
_SHIFT = 4  # sub-pixel bits of cv2 polygon coordinates


@dataclass(frozen=True)
class Level:
    """One rasterised level: the RGB texture and where it lies in the global frame."""

    image: np.ndarray  # (n, n, 3) uint8 RGB
    res: float
    x_left: float
    y_top: float


@dataclass(frozen=True)
class _Shape:
    """A polygon (list of rings) or polyline with its bounding box, ready to rasterise."""

    rings: tuple[np.ndarray, ...]
    bbox: tuple[float, float, float, float]
    color: tuple[float, float, float]
    width: float = 0.0  # > 0: draw the rings as lines of this width (metres)


def _shape(rings: list[np.ndarray], color, width: float = 0.0) -> _Shape:
    allp = np.concatenate(rings)
    lo, hi = allp.min(axis=0) - width, allp.max(axis=0) + width
    return _Shape(tuple(np.asarray(r, np.float64) for r in rings), (*lo, *hi), tuple(color), width)


def _poly_rings(geom) -> list[list[np.ndarray]]:
    out = []
    for g in getattr(geom, "geoms", [geom]):
        if g.is_empty or g.geom_type != "Polygon":
            continue
        out.append([np.asarray(g.exterior.coords)] + [np.asarray(r.coords) for r in g.interiors])
    return out


def smooth_tile(rng: np.random.Generator, size: int, octaves: tuple[int, ...]) -> np.ndarray:
    """Tileable smooth noise in about [-1, 1], ``(size, size)`` float32."""
    tile = np.zeros((size, size), np.float32)
    for i, cells in enumerate(octaves):
        coarse = rng.normal(size=(cells, cells)).astype(np.float32)
        big = cv2.resize(
            np.tile(coarse, (3, 3)), (3 * size, 3 * size), interpolation=cv2.INTER_CUBIC
        )
        tile += big[size : 2 * size, size : 2 * size] * 0.6**i
    return tile / max(1e-6, float(np.abs(tile).max()))


class GroundPainter:
    """Rasterises a world's ground (verge, pavement, asphalt, curbs, paint, shadows)."""

    def __init__(
        self,
        world: World,
        rng: np.random.Generator,
        image_scale: float,
        shadow: float = 0.0,
        ambient: float = 1.0,
    ) -> None:
        """Prepare the world's shapes.

        Args:
            world: what to draw.
            rng: the scene's generator (patches and noise tiles).
            image_scale: smaller images get coarser textures (down to 4x at scale 0.25).
            shadow: how much shadows darken the ground (0: none, 1: black).
            ambient: light where no lamp shines, for low light (1 by day).
        """
        self.world = world
        self.style = {**world.style, "shadow": shadow, "ambient": ambient}
        self.levels = [(res / min(1.0, max(image_scale, 0.25)), half) for res, half in LEVELS]
        st = self.style
        self.sidewalk = [_shape(r, st["sidewalk"]) for r in _poly_rings(world.sidewalk)]
        # Each road and junction has its own pavement tone (seams show where they meet).
        base = np.array(st["asphalt"])
        self.road = [
            _shape(r, base * rng.uniform(0.92, 1.08))
            for poly in world.road_polygons + world.junction_polygons
            for r in _poly_rings(poly)
        ]
        med = (70.0, 100.0, 50.0) if st["median"] == "grass" else st["sidewalk"]
        self.medians = [_shape(r, med) for m in world.medians for r in _poly_rings(m)]
        # The kerb's top just outside the road edge, a dirty gutter just inside it.
        kerb = world.surface.buffer(0.22, quad_segs=4).difference(world.surface)
        gutter = world.surface.difference(world.surface.buffer(-0.35, quad_segs=4))
        self.kerb = [_shape(r, st["curb"]) for r in _poly_rings(kerb)]
        dark = np.array(st["asphalt"]) * 0.78
        self.gutter = [_shape(r, dark) for r in _poly_rings(gutter)]
        tracks = []
        for lane in world.lanes:
            road = world.network.roads[lane.road]
            mid = (lane.inner + lane.outer) / 2
            s0, s1 = road.start_trim, road.line.length - road.end_trim
            for d in (-0.8, 0.8):
                tracks.append(road.line.strip(mid + d + 0.22, mid + d - 0.22, s0, s1))
        self.tracks = [_shape([t], np.array(st["asphalt"]) * 0.94) for t in tracks]
        paint = [p for d in world.dividers for p in d.paint]
        paint += [p for c in world.crossings for p in c.paint] + list(world.paint)
        self.paint = [_shape([p.outline], p.color) for p in paint]
        self.yellow = [sh for sh in self.paint if sh.color != WHITE]
        self.patches_under, self.patches_over = self._patches(rng)
        # Tileable noise as uint8 factors (128 = 1 for light, 255 = 1 for paint cover).
        tone = smooth_tile(rng, 256, (4, 8, 16))  # 40 m period: asphalt tone
        self.tone8 = np.clip(128.0 * (1.0 + 0.12 * tone), 0, 255).astype(np.uint8)
        wear = smooth_tile(rng, 256, (16, 32, 64))  # 8 m period: paint wear
        cover = np.clip(1.15 - st["wear"] * (1.0 + wear), 0.15, 1.0)
        self.wear8 = np.round(255.0 * cover).astype(np.uint8)
        grain = rng.normal(size=(256, 256))  # 6.4 m period: fine grain
        self.grain8 = np.clip(128.0 + 4.5 * grain, 0, 255).astype(np.uint8)

    def _patches(self, rng: np.random.Generator) -> tuple[list[_Shape], list[_Shape]]:
        """Repair patches, darker and lighter asphalt; some lie over the paint."""
        under, over = [], []
        roads = self.world.network.roads
        base = np.array(self.style["asphalt"])
        for _ in range(self.style["patches"]):
            road = roads[int(rng.integers(len(roads)))]
            s = float(rng.uniform(0, road.line.length))
            off = float(rng.uniform(-road.right_width, road.left_width))
            length, width = float(rng.uniform(1.0, 12.0)), float(rng.uniform(0.6, 4.0))
            ring = road.line.strip(off + width / 2, off - width / 2, s, s + length)
            tone = base * rng.uniform(0.7, 1.2)
            (over if rng.random() < 0.35 else under).append(_shape([ring], tone))
        for _ in range(self.style["patches"] // 3):  # manhole and drain covers
            road = roads[int(rng.integers(len(roads)))]
            s = float(rng.uniform(0, road.line.length))
            off = float(rng.uniform(-road.right_width + 0.5, road.left_width - 0.5))
            centre = road.line.point_at(s, off)
            ang = np.linspace(0, 2 * np.pi, 14, endpoint=False)
            ring = centre + 0.35 * np.stack([np.cos(ang), np.sin(ang)], 1)
            under.append(_shape([ring], base * rng.uniform(0.45, 0.7)))
        for _ in range(self.style["patches"] // 2):
            road = roads[int(rng.integers(len(roads)))]
            s = float(rng.uniform(0, road.line.length))
            off = float(rng.uniform(-road.right_width, road.left_width))
            crack = road.line.point_at(
                s + np.cumsum(rng.uniform(0.3, 1.0, 8)), off + np.cumsum(rng.normal(0, 0.3, 8))
            )
            under.append(_shape([crack], base * 0.55, 0.03))
        return under, over

    def _draw(self, img: np.ndarray, shapes: list[_Shape], lv: tuple, color=None) -> None:
        res, x_left, y_top, n = lv
        span = n * res
        for sh in shapes:
            x0, y0, x1, y1 = sh.bbox
            if x1 < x_left or x0 > x_left + span or y1 < y_top - span or y0 > y_top:
                continue
            pts = [
                np.round(
                    np.stack([(r[:, 0] - x_left) / res, (y_top - r[:, 1]) / res], 1)
                    * (1 << _SHIFT)
                ).astype(np.int32)
                for r in sh.rings
            ]
            c = sh.color if color is None else color
            if sh.width > 0:
                thick = max(1, round(sh.width / res))
                cv2.polylines(img, pts, False, c, thick, cv2.LINE_AA, _SHIFT)
            else:
                cv2.fillPoly(img, pts, c, cv2.LINE_AA, _SHIFT)

    def _noise(self, tile: np.ndarray, period: float, lv: tuple, coarse: int = 1) -> np.ndarray:
        """A tileable noise ``tile`` of ``period`` metres sampled on a level's texels.

        ``coarse`` > 1 samples every ``coarse``-th texel and interpolates (smooth noise).
        """
        res, x_left, y_top, n = lv
        if coarse > 1:
            m = -(-n // coarse)
            small = self._noise(tile, period, (res * coarse, x_left, y_top, m))
            return cv2.resize(small, (m * coarse, m * coarse), interpolation=cv2.INTER_LINEAR)[
                :n, :n
            ]
        size = tile.shape[0]
        k = size / period  # tile pixels per metre
        if res * k >= 1.0:  # coarser than the tile: pick the nearest tile pixels
            cols = np.floor((x_left + np.arange(n) * res) * k).astype(np.int64) % size
            rows = np.floor((-y_top + np.arange(n) * res) * k).astype(np.int64) % size
            return tile[np.ix_(rows, cols)]
        i0, j0 = int(np.floor(x_left * k)), int(np.floor(-y_top * k))
        m = int(np.ceil(n * res * k)) + 2
        patch = tile[np.ix_((j0 + np.arange(m)) % size, (i0 + np.arange(m)) % size)]
        warp = np.array([[res * k, 0, x_left * k - i0], [0, res * k, -y_top * k - j0]], np.float32)
        return cv2.warpAffine(
            patch,
            warp,
            (n, n),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )

    def render(
        self, center: np.ndarray, shadows: list[np.ndarray], lights: list[tuple]
    ) -> list[Level]:
        """Ground textures around ``center`` (global metres).

        Args:
            center: ``(2,)`` ego position.
            shadows: ground shadow polygons ``(K, 2)`` (global metres) to darken.
            lights: (``(2,)`` position, radius m, gain) light pools for low light; empty by day.
        """
        out = []
        st = self.style
        for res, half in self.levels:
            n = round(2 * half / res)
            x_left = float(np.floor(center[0] / res) * res - half)
            y_top = float(np.floor(center[1] / res) * res + half)
            lv = (res, x_left, y_top, n)
            img = np.empty((n, n, 3), np.uint8)
            img[:] = np.array(st["verge"], np.uint8)
            self._draw(img, self.sidewalk, lv)
            self._draw(img, self.road, lv)
            self._draw(img, self.medians, lv)
            self._draw(img, self.patches_under, lv)
            self._draw(img, self.kerb, lv)
            self._draw(img, self.gutter, lv)
            self._draw(img, self.tracks, lv)
            # Paint: an anti-aliased coverage mask, thinned by wear, over a colour layer.
            mask = np.zeros((n, n), np.uint8)
            self._draw(mask, self.paint, lv, color=(255,))
            if mask.any():
                colors = np.empty_like(img)
                colors[:] = WHITE
                self._draw(colors, self.yellow, lv)
                a8 = cv2.multiply(self._noise(self.wear8, 8.0, lv, 2), mask, scale=1.0 / 255.0)
                a = a8.astype(np.float32) * np.float32(1.0 / 255.0)
                img = cv2.blendLinear(img, colors, 1.0 - a, a)
            self._draw(img, self.patches_over, lv)
            # Light as uint8 (128 = 1.0): asphalt tone, fine grain, shadows, lamps by night.
            lu = self._noise(self.tone8, 40.0, lv, 4)
            if res < 0.05:
                lu = cv2.addWeighted(lu, 1.0, self._noise(self.grain8, 6.4, lv), 1.0, -128.0)
            if shadows:
                keep = np.full((n, n), 255, np.uint8)
                dark = (round(255 * (1.0 - st["shadow"])),)
                self._draw(keep, [_shape([s], dark) for s in shadows], lv)
                lu = cv2.multiply(lu, keep, scale=1.0 / 255.0)
            if lights:
                lu = np.clip(lu * self._lighting(lv, lights), 0, 255).astype(np.uint8)
            img = cv2.multiply(img, cv2.merge([lu, lu, lu]), scale=1.0 / 128.0)
            out.append(Level(img, res, x_left, y_top))
        return out

    def _lighting(self, lv: tuple, lights: list[tuple]) -> np.ndarray:
        res, x_left, y_top, n = lv
        small = max(1, round(1.0 / res))  # lighting at about 1 m resolution
        m = (n + small - 1) // small
        yy, xx = np.mgrid[0:m, 0:m].astype(np.float32)
        gx, gy = x_left + (xx + 0.5) * small * res, y_top - (yy + 0.5) * small * res
        field = np.full((m, m), self.style["ambient"], np.float32)
        for pos, radius, gain in lights:
            d2 = (gx - pos[0]) ** 2 + (gy - pos[1]) ** 2
            field += gain * np.exp(-d2 / (2 * radius**2))
        return cv2.resize(field, (n, n), interpolation=cv2.INTER_LINEAR)
