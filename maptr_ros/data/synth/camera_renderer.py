"""Camera images of the synthetic world with exact ground geometry.

The ground is the plane z = 0 of the global frame (the ego drives on flat ground), so a
texel of a top-down ground texture maps to a camera pixel through a homography: each
pixel shows the ground point its ray hits (``cv2.warpPerspective`` does the ray casting).
Above the horizon the sky is drawn; buildings, poles, trees and vehicles are prisms drawn
far to near. Light (sun, shadows, exposure, low light), haze, sensor noise and JPEG
compression make the pictures look like camera data.
"""

from __future__ import annotations

import cv2
import numpy as np

from maptr_ros.data.synth.lighting import CameraSky, Lighting
from maptr_ros.data.synth.props import Prism
from maptr_ros.data.synth.sensors import CameraModel
from maptr_ros.data.synth.texture import LEVELS, GroundPainter, Level, smooth_tile
from maptr_ros.data.synth.trajectory import EgoPose
from maptr_ros.data.synth.world import World
from maptr_ros.frames import invert_transform

_NEAR = 0.3  # near clipping plane, metres
_FAR_OBJECTS = 260.0
_SHADOW_RANGE = 70.0


class SceneRenderer:
    """Renders the camera images of a scene's key frames (the nuScenes six, or a rig's)."""

    def __init__(
        self,
        world: World,
        cameras: dict[str, CameraModel],
        light: Lighting,
        rng: np.random.Generator,
        image_scale: float,
    ) -> None:
        self.world = world
        self.light = light
        self.painter = GroundPainter(world, rng, image_scale, light.shadow, light.ambient)
        clouds = (smooth_tile(rng, 256, (3, 6, 12, 24)) + 1) / 2
        self.cameras = {n: CameraSky(c, light, clouds, rng) for n, c in cameras.items()}
        # one noise field for every camera: as large as the largest image
        height = max(c.height for c in cameras.values())
        width = max(c.width for c in cameras.values())
        noise = rng.standard_normal((height + 32, width + 32, 3), dtype=np.float32)
        self.noise_pos = np.clip(noise * light.noise, 0, 255).astype(np.uint8)
        self.noise_neg = np.clip(-noise * light.noise, 0, 255).astype(np.uint8)
        self.scale = image_scale
        self.statics = world.props.statics
        cen = (
            np.array([p.footprint.mean(axis=0) for p in self.statics])
            if self.statics
            else np.zeros((0, 2))
        )
        self.static_centers = cen

    def _dynamic(self, pose: EgoPose) -> list[Prism]:
        return self.world.props.vehicle_prisms(self.world.network, pose.t, pose.xy)

    def _shadows(self, prisms: list[Prism], ego: np.ndarray) -> list[np.ndarray]:
        sun = self.light.sun
        shift = -sun[:2] / max(sun[2], 0.2)
        out = []
        for p in prisms:
            c = p.footprint.mean(axis=0)
            if np.linalg.norm(c - ego) > _SHADOW_RANGE + p.z1 * np.linalg.norm(shift):
                continue
            pts = np.concatenate([p.footprint + shift * p.z0, p.footprint + shift * p.z1])
            hull = cv2.convexHull(pts.astype(np.float32))[:, 0, :].astype(np.float64)
            out.append(hull)
        return out

    def _lights(self, pose: EgoPose, dynamic: list[Prism]) -> list[tuple]:
        if not self.light.night:
            return []
        fwd = np.array([np.cos(pose.yaw), np.sin(pose.yaw)])
        lights = [(pose.xy + fwd * 9.0, 4.5, 0.7), (pose.xy + fwd * 20.0, 7.0, 0.3)]
        for p, c in zip(self.statics, self.static_centers, strict=True):
            if p.kind == "pole" and np.linalg.norm(c - pose.xy) < 90.0:
                lights.append((c, 5.5, 0.45))
        for p in dynamic:
            if p.kind == "body":
                fp = p.footprint
                front = (fp[1] + fp[2]) / 2
                ahead = front + (front - fp.mean(axis=0)) * 1.5
                lights.append((ahead, 3.0, 0.35))
        return lights

    def render(self, pose: EgoPose) -> dict[str, np.ndarray]:
        """RGB images ``(H, W, 3)`` uint8 of every camera at a key frame (before JPEG)."""
        dynamic = self._dynamic(pose)
        near = (
            np.linalg.norm(self.static_centers - pose.xy, axis=1) < _FAR_OBJECTS
            if len(self.statics)
            else []
        )
        statics = [p for p, k in zip(self.statics, near, strict=True) if k]
        prisms = statics + dynamic
        shadows = self._shadows(prisms, pose.xy) if self.light.shadow > 0 else []
        levels = self.painter.render(pose.xy, shadows, self._lights(pose, dynamic))
        bounds = _bounding_spheres(prisms)
        T_global_from_ego = pose.T_global_from_ego()
        out = {}
        for name, setup in self.cameras.items():
            T_cam_from_global = invert_transform(T_global_from_ego @ setup.cam.T_ego_from_cam)
            img = self._ground(setup, levels, T_cam_from_global)
            img = cv2.blendLinear(img, setup.sky, setup.w_ground, setup.w_sky)
            self._objects(img, setup, prisms, T_cam_from_global, bounds)
            out[name] = self._finish(img, setup)
        return out

    def _ground(
        self, setup: CameraSky, levels: list[Level], T_cam_from_global: np.ndarray
    ) -> np.ndarray:
        cam = setup.cam
        img = np.zeros((cam.height, cam.width, 3), np.uint8)
        P = cam.K @ T_cam_from_global[:3, :]
        for lv, (_, half) in reversed(list(zip(levels, LEVELS, strict=True))):
            # Coarse first; finer levels overwrite where they reach. Only the rows that can see
            # the level's window are warped.
            r0 = setup.first_rows[half]
            if r0 >= cam.height:
                continue
            A = np.array([[lv.res, 0, lv.x_left], [0, -lv.res, lv.y_top], [0, 0, 0], [0, 0, 1]])
            H = np.array([[1.0, 0, 0], [0, 1, -r0], [0, 0, 1]]) @ P @ A
            cv2.warpPerspective(
                lv.image,
                H,
                (cam.width, cam.height - r0),
                dst=img[r0:],
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_TRANSPARENT,
            )
        return img

    def _objects(
        self,
        img: np.ndarray,
        setup: CameraSky,
        prisms: list[Prism],
        T: np.ndarray,
        bounds: tuple[np.ndarray, np.ndarray],
    ) -> None:
        cam_pos = invert_transform(T)[:3, 3]
        if not prisms:
            return
        K = setup.cam.K
        centers, radius = bounds
        cc = centers @ T[:3, :3].T + T[:3, 3]
        half_fov = setup.cam.width / (2 * K[0, 0]) * 1.15
        seen = (cc[:, 2] + radius > _NEAR) & (
            np.abs(cc[:, 0]) - radius < (np.maximum(cc[:, 2], 0) + radius) * half_fov
        )
        dists = np.hypot(centers[:, 0] - cam_pos[0], centers[:, 1] - cam_pos[1])
        # Wheels go under their body: drawn just before it.
        order = [
            (float(dists[i]) + (0.05 if prisms[i].kind == "wheels" else 0.0), int(i))
            for i in np.nonzero(seen)[0]
        ]
        order.sort(reverse=True)
        for dist, i in order:
            self._prism(img, K, T, prisms[i], dist, cam_pos)

    def _prism(
        self,
        img: np.ndarray,
        K: np.ndarray,
        T: np.ndarray,
        p: Prism,
        dist: float,
        cam_pos: np.ndarray,
    ) -> None:
        """Draw the faces of ``p`` that face the camera, ``dist`` metres away, shaded and
        hazed (building windows and night lamps on them)."""
        light = self.light
        fp = p.footprint
        k = len(fp)
        bottom = np.concatenate([fp, np.full((k, 1), p.z0)], 1)
        top = np.concatenate([fp, np.full((k, 1), p.z1)], 1)
        cb, ct = bottom @ T[:3, :3].T + T[:3, 3], top @ T[:3, :3].T + T[:3, 3]
        if max(cb[:, 2].max(), ct[:, 2].max()) < _NEAR:
            return
        haze = 1.0 - np.exp(-dist / light.fog)
        base = np.asarray(p.color, np.float64)
        faces = _facing_faces(p, cb, ct, cam_pos)
        for poly, normal, j in faces:
            if normal is None:
                shade = 0.75 + 0.35 * max(light.sun[2], 0.0) if j == -1 else 0.45
            else:
                shade = 0.62 + 0.45 * max(0.0, float(normal @ light.sun[:2]))
            color = base * (0.9 if p.kind != "cabin" or j == -1 else 0.3)
            if p.kind == "cabin" and j != -1:
                color = np.array([35.0, 42.0, 50.0])
            color = color * shade * (light.ambient * 1.5 if light.night else 1.0)
            color = color * (1 - haze) + light.haze * haze
            pts = _project(poly, K)
            if pts is not None:
                cv2.fillPoly(img, [pts], tuple(float(v) for v in color), cv2.LINE_AA, 3)
            if p.kind == "building" and normal is not None and dist < 110.0:
                self._windows(img, K, T, p, j, normal, haze, shade)
        if light.night and p.kind == "body":
            self._lamps(img, K, T, p, cam_pos)

    def _windows(self, img, K, T, p: Prism, j: int, normal, haze: float, shade: float) -> None:
        a, b = p.footprint[j], p.footprint[(j + 1) % len(p.footprint)]
        width = float(np.linalg.norm(b - a))
        # The building's own window style, from a hash of where it stands.
        style = np.random.default_rng(abs(int(p.footprint[0, 0] * 97 + p.footprint[0, 1] * 13)))
        glassy = style.random() < 0.12
        pitch, floor = style.uniform(2.6, 4.0), style.uniform(3.0, 3.6)
        win_w = pitch * (0.92 if glassy else style.uniform(0.45, 0.8))
        win_h = floor * (0.85 if glassy else style.uniform(0.4, 0.6))
        cols, floors = int(width // pitch), int((p.z1 - 1.0) // floor)
        if cols < 1 or floors < 1:
            return
        t = (b - a) / width
        u0 = (width - cols * pitch) / 2
        ii, ff = np.meshgrid(np.arange(cols), np.arange(floors))
        x0 = u0 + ii.ravel() * pitch + (pitch - win_w) / 2
        z0 = 1.0 + ff.ravel() * floor + (floor - win_h) / 2
        corners = [(0.0, 0.0), (win_w, 0.0), (win_w, win_h), (0.0, win_h)]
        seed = int(style.integers(1 << 30))
        tint = style.uniform(0.8, 1.2)
        pts = np.stack(
            [
                np.column_stack(
                    [
                        a[0] + t[0] * (x0 + dx) + normal[0] * 0.05,
                        a[1] + t[1] * (x0 + dx) + normal[1] * 0.05,
                        z0 + dz,
                    ]
                )
                for dx, dz in corners
            ],
            1,
        )  # (n, 4, 3) window corners, global metres
        cam = pts @ T[:3, :3].T + T[:3, 3]
        ok = (cam[..., 2] > _NEAR).all(axis=1)
        if not ok.any():
            return
        cam = cam[ok]
        uv = cam[..., :2] / cam[..., 2:3] * np.array([K[0, 0], K[1, 1]]) + K[:2, 2]
        light = self.light
        glass = np.array([45.0, 55.0, 68.0]) * (1.4 if glassy else 1.0) * tint * shade
        if light.night:
            glass = np.array([200.0, 170.0, 110.0]) * 0.8
        glass = glass * (1 - haze) + light.haze * haze
        polys = [np.round(q * 8).astype(np.int32) for q in uv]
        if light.night:
            keep = np.random.default_rng(seed).random(len(polys)) < 0.35
            polys = [q for q, k in zip(polys, keep, strict=True) if k]
        cv2.fillPoly(img, polys, tuple(float(v) for v in glass), cv2.LINE_AA, 3)

    def _lamps(self, img, K, T, p: Prism, cam_pos) -> None:
        fp = p.footprint
        center = fp.mean(axis=0)
        for e0, e1, color in ((1, 2, (255, 250, 225)), (3, 0, (230, 30, 25))):
            mid = (fp[e0] + fp[e1]) / 2
            if (mid - center) @ (cam_pos[:2] - mid) <= 0:
                continue
            for frac in (0.2, 0.8):
                q = fp[e0] + (fp[e1] - fp[e0]) * frac
                pt = np.array([q[0], q[1], 0.75]) @ T[:3, :3].T + T[:3, 3]
                if pt[2] > _NEAR:
                    uv = K[:2, :2] @ (pt[:2] / pt[2]) + K[:2, 2]
                    r = max(1, int(K[0, 0] * 0.15 / pt[2]))
                    cv2.circle(img, (int(uv[0]), int(uv[1])), r, color, -1, cv2.LINE_AA)

    def _finish(self, img: np.ndarray, setup: CameraSky) -> np.ndarray:
        light = self.light
        gain = light.exposure * setup.gain
        x = np.arange(256, dtype=np.float64) / 255.0
        lut = np.stack(
            [np.clip((x * gain * wb) ** light.gamma, 0, 1) * 255 for wb in light.white_balance], -1
        )
        img = cv2.LUT(img, lut.astype(np.uint8)[None])
        if self.scale >= 0.5:
            img = cv2.GaussianBlur(img, (3, 3), 0.6)
        rng = np.random.default_rng(int(img[::97, ::89].sum()))
        oy, ox = rng.integers(0, 32, 2)
        h, w = img.shape[:2]
        img = cv2.add(img, self.noise_pos[oy : oy + h, ox : ox + w])
        return cv2.subtract(img, self.noise_neg[oy : oy + h, ox : ox + w])


def _bounding_spheres(prisms: list[Prism]) -> tuple[np.ndarray, np.ndarray]:
    """Centres ``(N, 3)`` and radii ``(N,)`` of spheres around the prisms."""
    if not prisms:
        return np.zeros((0, 3)), np.zeros(0)
    centers = np.array([[*p.footprint.mean(axis=0), (p.z0 + p.z1) / 2] for p in prisms])
    radius = np.array(
        [
            np.abs(p.footprint - c[:2]).max() * 1.42 + (p.z1 - p.z0) / 2
            for p, c in zip(prisms, centers, strict=True)
        ]
    )
    return centers, radius


def _project(poly_cam: np.ndarray, K: np.ndarray) -> np.ndarray | None:
    """Clip a camera-frame polygon ``(K, 3)`` at the near plane; project it (3 sub-pixel bits)."""
    if poly_cam[:, 2].min() >= _NEAR:  # the common case: nothing to clip
        uv = poly_cam[:, :2] / poly_cam[:, 2:3] * (K[0, 0], K[1, 1]) + K[:2, 2]
        return np.round(np.clip(uv, -1e5, 1e5) * 8).astype(np.int32)
    pts = []
    n = len(poly_cam)
    for i in range(n):
        a, b = poly_cam[i], poly_cam[(i + 1) % n]
        ina, inb = a[2] >= _NEAR, b[2] >= _NEAR
        if ina:
            pts.append(a)
        if ina != inb:
            t = (_NEAR - a[2]) / (b[2] - a[2])
            pts.append(a + t * (b - a))
    if len(pts) < 3:
        return None
    p = np.array(pts)
    uv = p[:, :2] / p[:, 2:3] * np.array([K[0, 0], K[1, 1]]) + K[:2, 2]
    uv = np.clip(uv, -1e5, 1e5)
    return np.round(uv * 8).astype(np.int32)


def _facing_faces(p: Prism, cb: np.ndarray, ct: np.ndarray, cam_pos: np.ndarray) -> list:
    """The faces of prism ``p`` that face the camera at ``cam_pos`` (world): ``(corners in
    the camera frame (4 or k, 3), outward normal (2,) or None, index)``, the side faces by
    footprint edge ``j``, the top ``-1``, the bottom ``-2``; ``cb``/``ct`` are the bottom and
    top footprint corners in the camera frame."""
    fp = p.footprint
    k = len(fp)
    faces = []
    for j in range(k):
        a, b = fp[j], fp[(j + 1) % k]
        normal = np.array([b[1] - a[1], a[0] - b[0]])
        if normal @ (cam_pos[:2] - a) <= 0:
            continue
        normal = normal / max(np.linalg.norm(normal), 1e-9)
        faces.append((np.array([cb[j], cb[(j + 1) % k], ct[(j + 1) % k], ct[j]]), normal, j))
    if cam_pos[2] > p.z1:
        faces.append((ct, None, -1))
    if cam_pos[2] < p.z0:
        faces.append((cb, None, -2))
    return faces
