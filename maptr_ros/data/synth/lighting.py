"""Scene light and what each camera sees of the sky.

``Lighting`` holds the sun, shadows, exposure, haze and low light of a scene.
``CameraSky`` is computed once per camera and scene: the sky colour and the haze weight of
every pixel (how much of the ground it still shows), vignetting included.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from maptr_ros.data.synth.sensors import CameraModel
from maptr_ros.data.synth.texture import LEVELS


@dataclass(frozen=True)
class Lighting:
    """Scene light: sun direction, shadows, exposure, low light, haze."""

    sun: np.ndarray  # (3,) unit vector towards the sun
    shadow: float
    exposure: float
    white_balance: np.ndarray  # (3,) RGB gains
    gamma: float
    night: bool
    ambient: float
    fog: float  # haze distance, metres
    haze: np.ndarray  # (3,) RGB
    zenith: np.ndarray
    horizon: np.ndarray
    noise: float


def scene_lighting(rng: np.random.Generator, night: bool) -> Lighting:
    """Random light for a scene; ``night`` gives a dark sky, street lights and headlights."""
    az, el = rng.uniform(-np.pi, np.pi), np.deg2rad(rng.uniform(15.0, 70.0))
    sun = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    overcast = rng.random() < 0.35
    if night:
        return Lighting(
            sun,
            0.0,
            float(rng.uniform(0.95, 1.3)),
            np.array([1.05, 0.97, 0.85]),
            1.0,
            True,
            float(rng.uniform(0.12, 0.25)),
            250.0,
            np.array([25.0, 25.0, 32.0]),
            np.array([8.0, 10.0, 20.0]),
            np.array([35.0, 32.0, 38.0]),
            7.0,
        )
    if not overcast and rng.random() < 0.2:  # low, warm sun: long shadows
        el = np.deg2rad(rng.uniform(5.0, 15.0))
        sun = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        warm = np.array([1.08, 1.0, 0.86])
    else:
        warm = np.ones(3)
    haze = np.array([200.0, 205.0, 212.0]) * rng.uniform(0.85, 1.05)
    zenith = (
        np.array([150.0, 150.0, 155.0])
        if overcast
        else np.array([70.0, 125.0, 205.0]) * rng.uniform(0.8, 1.1)
    )
    return Lighting(
        sun,
        float(rng.uniform(0.1, 0.25) if overcast else rng.uniform(0.35, 0.6)),
        float(rng.uniform(0.85, 1.2)),
        rng.uniform(0.95, 1.05, 3) * warm,
        float(rng.uniform(0.9, 1.1)),
        False,
        1.0,
        float(rng.uniform(250.0, 900.0)),
        haze,
        zenith,
        haze * np.array([1.02, 1.0, 0.98]),
        2.5,
    )


class CameraSky:
    """What stays fixed for a camera during a scene: sky, haze, vignette, noise."""

    def __init__(
        self, cam: CameraModel, light: Lighting, clouds: np.ndarray, rng: np.random.Generator
    ) -> None:
        self.cam = cam
        w, h = cam.width, cam.height
        # Smooth per-pixel quantities are computed on a coarse grid, then resized.
        step = max(1, round(4 * w / 1600))
        wc, hc = -(-w // step), -(-h // step)
        u, v = np.meshgrid(
            np.arange(wc, dtype=np.float32) * step + (step - 1) / 2,
            np.arange(hc, dtype=np.float32) * step + (step - 1) / 2,
        )
        T = cam.T_ego_from_cam
        d = np.stack([u, v, np.ones_like(u)], -1) @ (T[:3, :3] @ np.linalg.inv(cam.K)).T.astype(
            np.float32
        )
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        below = d[..., 2] < -1e-4
        with np.errstate(divide="ignore"):
            rng_m = np.where(below, -T[2, 3] / d[..., 2], np.inf)
        ground = rng_m[..., None] * d[..., :2] + T[:2, 3].astype(np.float32)  # ego frame
        dist = np.where(
            below, np.linalg.norm(np.where(below[..., None], ground, 0), axis=-1), np.inf
        )
        self.first_rows = {}
        for half in sorted({half for _, half in LEVELS}):
            rows = np.nonzero((dist < half * 1.42 + 1.0).any(axis=1))[0]
            self.first_rows[half] = max(0, int(rows[0]) * step - step) if len(rows) else h
        weight = np.maximum(
            1.0 - np.exp(-rng_m / light.fog), np.clip((rng_m - 120.0) / 75.0, 0, 1)
        )
        weight[~below] = 1.0
        elev = np.arcsin(np.clip(d[..., 2], -1, 1))
        t = np.clip(elev / 0.6, 0.0, 1.0) ** 0.6
        sky = light.horizon * (1 - t[..., None]) + light.zenith * t[..., None]
        if not light.night:
            az = np.arctan2(d[..., 1], d[..., 0])
            cl = cv2.remap(
                clouds,
                (az / np.pi * 128 + 128).astype(np.float32),
                (np.clip(elev, 0, 1) * 600).astype(np.float32),
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_WRAP,
            )
            cover = (np.clip(cl * 1.4 - 0.2, 0, 1) * (elev > 0))[..., None]
            sky = sky * (1 - 0.7 * cover) + 235.0 * 0.7 * cover
        sky = np.where((below & (rng_m < 195.0))[..., None], light.haze, sky)
        r2 = ((u - w / 2) ** 2 + (v - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
        vig = 1.0 - float(rng.uniform(0.15, 0.35)) * r2

        def up(a: np.ndarray) -> np.ndarray:
            return cv2.resize(a.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)

        self.sky = np.clip(up(sky), 0, 255).astype(np.uint8)
        self.w_ground = up((1.0 - weight) * vig)
        self.w_sky = up(weight * vig)
        self.gain = float(rng.uniform(0.9, 1.1))
