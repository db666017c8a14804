"""A LiDAR scan of the synthetic world: rays from ``LIDAR_TOP`` against the ground and the props.

The sensor is a spinning multi-beam LiDAR like the nuScenes HDL-32E: ``beams`` lasers spread
evenly in elevation (-30 to +10 degrees), each fired at ``azimuths`` evenly spaced angles per
turn, the whole turn taken at the key frame's instant (no motion distortion), no range noise,
no drop-outs. Every ray stops at the nearest of

* the ground, the plane z = 0 of the global frame (the plane the cameras' ground texture lies
  on, ``maptr_ros.data.synth.camera_renderer``), and
* the props' vertical prisms (``maptr_ros.data.synth.props``: buildings, poles, trees, people
  and the vehicles where they are at that instant), each a convex footprint extruded between
  two heights, intersected exactly (Cyrus-Beck clipping against the footprint's edges and the
  two caps).

Rays that hit nothing within ``max_range`` (the sky) give no point. Points are returned in the
``LIDAR_TOP`` frame (the BEV frame, ``maptr_ros.frames``) in the nuScenes ``.pcd.bin`` layout:
float32 ``(x, y, z, intensity, ring)``, ring 0 the lowest beam.

A prism is tested only against the rays that can reach it: the beams whose elevation meets
its height range between its nearest and farthest distance (before the beam reaches the
ground), and of those the firings whose azimuth falls inside its angular extent (rays sorted
by azimuth per beam, so each prism and beam take one contiguous run). The static props are
prepared once per scene (``LidarScanner``); a key frame adds its vehicles.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from maptr_ros.data.synth.props import Prism

#: Intensity (0-255, as nuScenes stores it) of what a ray hits, by prism kind; ground otherwise.
INTENSITY: dict[str, float] = {
    "ground": 6.0,
    "building": 30.0,
    "pole": 60.0,
    "tree": 12.0,
    "canopy": 10.0,
    "person": 20.0,
    "body": 80.0,
    "cabin": 40.0,
    "wheels": 5.0,
}
_DEFAULT_INTENSITY = 25.0
_EPS = 1e-9


@dataclass(frozen=True)
class LidarPattern:
    """The scan pattern of the synthetic ``LIDAR_TOP``.

    Attributes:
        beams: lasers, evenly spaced in elevation; ``ring`` 0 is the lowest.
        elevation_deg: elevation of the lowest and highest beam, degrees above the sensor's
            horizontal plane.
        azimuths: firings per turn, evenly spaced over 360 degrees.
        max_range: farthest return, metres.
        min_range: nearest return, metres (closer hits are dropped, as real sensors do).
    """

    beams: int = 32
    elevation_deg: tuple[float, float] = (-30.0, 10.0)
    azimuths: int = 1024
    max_range: float = 70.0
    min_range: float = 1.0

    def directions(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit ray directions ``(R, 3)`` in the LiDAR frame and their ring ``(R,)`` int,
        ``R = beams * azimuths``, beam-major."""
        elev = np.deg2rad(np.linspace(*self.elevation_deg, self.beams))
        azim = np.arange(self.azimuths) * (2.0 * np.pi / self.azimuths)
        el, az = np.meshgrid(elev, azim, indexing="ij")  # (beams, azimuths)
        dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
        ring = np.repeat(np.arange(self.beams), self.azimuths)
        return dirs.reshape(-1, 3), ring


@dataclass(frozen=True)
class _PrismGroup:
    """Prisms of one footprint vertex count K, as arrays (global metres)."""

    foot: np.ndarray  # (N, K, 2) counter-clockwise
    z0: np.ndarray  # (N,)
    z1: np.ndarray  # (N,)
    intensity: np.ndarray  # (N,)
    centre: np.ndarray  # (N, 2) vertex mean
    radius: np.ndarray  # (N,) farthest vertex from the centre


def _groups(prisms: Sequence[Prism]) -> list[_PrismGroup]:
    """The prisms split by footprint vertex count (so no edge is padding)."""
    by_k: dict[int, list[Prism]] = {}
    for p in prisms:
        by_k.setdefault(len(p.footprint), []).append(p)
    out = []
    for _, group in sorted(by_k.items()):
        foot = np.stack([np.asarray(p.footprint, dtype=np.float64) for p in group])
        x, y = foot[..., 0], foot[..., 1]
        clockwise = np.sum(x * np.roll(y, -1, 1) - np.roll(x, -1, 1) * y, axis=1) < 0
        foot[clockwise] = foot[clockwise, ::-1]
        centre = foot.mean(axis=1)
        out.append(
            _PrismGroup(
                foot=foot,
                z0=np.array([p.z0 for p in group], dtype=np.float64),
                z1=np.array([p.z1 for p in group], dtype=np.float64),
                intensity=np.array(
                    [INTENSITY.get(p.kind, _DEFAULT_INTENSITY) for p in group], dtype=np.float64
                ),
                centre=centre,
                radius=np.linalg.norm(foot - centre[:, None], axis=2).max(axis=1),
            )
        )
    return out


class LidarScanner:
    """Scans of one scene: the static props prepared once, a key frame adds what moves.

    Args:
        statics: the props that stay put (buildings, poles, trees, people), global metres.
        pattern: the scan pattern (None: ``LidarPattern()``).
    """

    def __init__(self, statics: Sequence[Prism], pattern: LidarPattern | None = None) -> None:
        self.pattern = pattern or LidarPattern()
        self.dirs_lidar, self.ring = self.pattern.directions()  # (R, 3), (R,)
        self._statics = _groups(statics)

    def scan(self, T_global_from_lidar: np.ndarray, dynamic: Sequence[Prism] = ()) -> np.ndarray:
        """One turn at a pose: points ``(P, 5)`` float32 in the LiDAR frame, ``(x, y, z,
        intensity, ring)``.

        Args:
            T_global_from_lidar: ``(4, 4)`` the sensor's pose (ego pose times the mounting).
            dynamic: the prisms of that instant besides the statics (the vehicles).
        """
        pat = self.pattern
        dirs = self.dirs_lidar @ T_global_from_lidar[:3, :3].T  # (R, 3) global
        origin = np.asarray(T_global_from_lidar[:3, 3], dtype=np.float64)
        t_hit = np.full(len(dirs), np.inf)
        down = dirs[:, 2] < -_EPS
        t_hit[down] = -origin[2] / dirs[down, 2]  # the ground, global z = 0
        intensity = np.full(len(dirs), INTENSITY["ground"])
        rays = _BeamRays(dirs, pat.beams, pat.azimuths)
        for group in [*self._statics, *_groups(dynamic)]:
            ray, t, value = _group_hits(group, rays, origin, pat.max_range)
            t_group = np.full(len(dirs), np.inf)
            np.minimum.at(t_group, ray, t)
            win = t == t_group[ray]
            closer = t_group[ray[win]] < t_hit[ray[win]]
            t_hit[ray[win][closer]] = t[win][closer]
            intensity[ray[win][closer]] = value[win][closer]
        keep = (t_hit >= pat.min_range) & (t_hit <= pat.max_range)
        pts = self.dirs_lidar[keep] * t_hit[keep, None]  # the sensor is the frame's origin
        return np.concatenate(
            [pts, intensity[keep, None], self.ring[keep, None].astype(np.float64)], axis=1
        ).astype(np.float32)


def scan(
    prisms: Sequence[Prism], T_global_from_lidar: np.ndarray, pattern: LidarPattern | None = None
) -> np.ndarray:
    """One LiDAR turn against ``prisms`` (global metres) at a pose: ``LidarScanner.scan``."""
    return LidarScanner(prisms, pattern).scan(T_global_from_lidar)


class _BeamRays:
    """The rays of one scan in global directions, indexed per beam by azimuth.

    ``key`` holds every ray's global azimuth plus ``8 * beam``, sorted: per beam the rays in
    azimuth order, beams one after the other, so one ``searchsorted`` finds a run of any beam.
    """

    def __init__(self, dirs: np.ndarray, beams: int, azimuths: int) -> None:
        self.dirs = dirs
        az = np.arctan2(dirs[:, 1], dirs[:, 0]).reshape(beams, azimuths)
        order = np.argsort(az, axis=1, kind="stable")  # (B, A)
        self.order = (order + np.arange(beams)[:, None] * azimuths).ravel()  # ray ids
        self.key = (np.take_along_axis(az, order, 1) + 8.0 * np.arange(beams)[:, None]).ravel()
        tan = dirs[:, 2] / np.maximum(np.hypot(dirs[:, 0], dirs[:, 1]), _EPS)
        tan = tan.reshape(beams, azimuths)
        self.tan_min, self.tan_max = tan.min(axis=1), tan.max(axis=1)  # (B,) per beam


def _beams_meeting(
    group: _PrismGroup,
    index: np.ndarray,
    dist: np.ndarray,
    rays: _BeamRays,
    oz: float,
    rmax: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (prism, beam) whose rays can meet the prism: between its nearest and farthest
    horizontal distance (cut where the beam reaches the ground or ``rmax``), the beam's height
    range overlaps the prism's."""
    r_near = np.maximum(dist - group.radius[index], 0.0)[:, None]  # (N, 1)
    r_far = (dist + group.radius[index])[:, None]
    tmin, tmax = rays.tan_min[None], rays.tan_max[None]  # (1, B)
    with np.errstate(divide="ignore"):
        r_ground = np.where(tmax < 0, oz / -np.minimum(tmax, -_EPS), np.inf)
    r_end = np.minimum(np.minimum(r_far, r_ground), rmax)
    h_lo = oz + np.minimum(r_near * tmin, r_end * tmin)
    h_hi = oz + np.maximum(r_near * tmax, r_end * tmax)
    ok = (r_near <= r_end) & (h_lo <= group.z1[index, None]) & (h_hi >= group.z0[index, None])
    pi, beam = np.nonzero(ok)
    return index[pi], beam


def _azimuth_runs(
    group: _PrismGroup, prism: np.ndarray, beam: np.ndarray, rays: _BeamRays, origin: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (prism, ray) of the rays of each (prism, beam) whose azimuth lies within the
    prism's angular extent from ``origin`` (all of the beam for a prism around the sensor)."""
    rel = group.foot[prism] - origin[:2]  # (M, K, 2)
    centre = group.centre[prism] - origin[:2]
    c_ang = np.arctan2(centre[:, 1], centre[:, 0])
    ang = np.arctan2(rel[..., 1], rel[..., 0]) - c_ang[:, None]
    ang = (ang + np.pi) % (2.0 * np.pi) - np.pi  # relative to the centre's direction
    lo, hi = c_ang + ang.min(axis=1), c_ang + ang.max(axis=1)
    around = (hi - lo) > np.pi - 1e-6  # the sensor is (nearly) inside the footprint
    lo = np.where(around, -np.pi, lo)
    hi = np.where(around, np.pi, hi)
    shift = np.floor((lo + np.pi) / (2.0 * np.pi)) * 2.0 * np.pi  # lo into [-pi, pi)
    lo, hi = lo - shift, hi - shift
    wraps = np.flatnonzero(hi > np.pi)  # a second run from -pi
    run_prism = np.concatenate([prism, prism[wraps]])
    run_beam = np.concatenate([beam, beam[wraps]])
    a = np.concatenate([lo, np.full(len(wraps), -np.pi)]) + 8.0 * run_beam
    b = np.concatenate([np.minimum(hi, np.pi), hi[wraps] - 2.0 * np.pi]) + 8.0 * run_beam
    start = np.searchsorted(rays.key, a, side="left")
    count = np.maximum(np.searchsorted(rays.key, b, side="right") - start, 0)
    offsets = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
    return np.repeat(run_prism, count), rays.order[np.repeat(start, count) + offsets]


def _group_hits(
    group: _PrismGroup, rays: _BeamRays, origin: np.ndarray, max_range: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every hit of the group's prisms: ray ids, distances and the prisms' intensities."""
    dist = np.linalg.norm(group.centre - origin[:2], axis=1)
    index = np.flatnonzero(dist - group.radius <= max_range)
    prism, beam = _beams_meeting(group, index, dist[index], rays, float(origin[2]), max_range)
    prism, ray = _azimuth_runs(group, prism, beam, rays, origin)
    t = _clip_rays(group.foot[prism], group.z0[prism], group.z1[prism], rays.dirs[ray], origin)
    hit = np.isfinite(t)
    return ray[hit], t[hit], group.intensity[prism[hit]]


def _clip_rays(
    foot: np.ndarray, z0: np.ndarray, z1: np.ndarray, d: np.ndarray, origin: np.ndarray
) -> np.ndarray:
    """Entry distance ``(M,)`` of ray ``o + t d`` into prism ``m`` (inf for a miss, or when the
    sensor is inside it): Cyrus-Beck against the footprint ``(M, K, 2)`` and ``z0 <= z <= z1``."""
    a = foot
    b = np.roll(foot, -1, axis=1)
    normal = np.stack([b[..., 1] - a[..., 1], a[..., 0] - b[..., 0]], -1)  # (M, K, 2) outward
    num = np.einsum("mkc,mkc->mk", normal, a - origin[:2])  # inside: t * den <= num
    den = np.einsum("mkc,mc->mk", normal, d[:, :2])
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = num / den
    t_in = np.max(np.where(den < -_EPS, ratio, -np.inf), axis=1)
    t_out = np.min(np.where(den > _EPS, ratio, np.inf), axis=1)
    parallel_out = np.any((np.abs(den) <= _EPS) & (num < -_EPS), axis=1)
    dz = d[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        tz0, tz1 = (z0 - origin[2]) / dz, (z1 - origin[2]) / dz
    flat = np.abs(dz) <= _EPS
    z_in = np.where(flat, -np.inf, np.minimum(tz0, tz1))
    z_out = np.where(flat, np.inf, np.maximum(tz0, tz1))
    flat_out = flat & ((origin[2] < z0) | (origin[2] > z1))
    t_in, t_out = np.maximum(t_in, z_in), np.minimum(t_out, z_out)
    hit = (t_in <= t_out) & (t_in > 0.0) & ~parallel_out & ~flat_out
    return np.where(hit, t_in, np.inf)
