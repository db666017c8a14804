"""The random augmentations of training samples.

The reference's (``photometric_distortion`` as in mmdet's ``PhotoMetricDistortion``,
``grid_mask`` as MapTR's ``GridMask``) and two of this project's (``perturb_extrinsics``,
camera dropout in the dataset). The deterministic preprocessing they follow is the
network's own, in ``maptr_ros.camera.preprocess``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class AugmentConfig:
    """Random augmentations of training samples.

    Attributes:
        photometric: mmdet-style photometric distortion per image.
        gridmask: MapTR's GridMask on the normalised, padded images of a sample.
        gridmask_prob: probability that GridMask is applied to a sample (reference: 0.7).
        extrinsic_noise_translation: sigma of the noise added to each camera's position, m.
        extrinsic_noise_rotation: sigma of the noise rotation of each camera, radians per axis.
        camera_dropout: probability that a camera is dropped (image zeroed, mask False); at
            least one camera is always kept.
    """

    photometric: bool = True
    gridmask: bool = True
    gridmask_prob: float = 0.7
    extrinsic_noise_translation: float = 0.0
    extrinsic_noise_rotation: float = 0.0
    camera_dropout: float = 0.0


def photometric_distortion(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """mmdet's ``PhotoMetricDistortion`` on an RGB float32 image ``(H, W, 3)``, 0-255.

    Each step happens with probability 0.5: brightness (add U(-32, 32)), contrast (multiply
    by U(0.5, 1.5), before or after the colour steps, at random), saturation (multiply by
    U(0.5, 1.5)), hue (shift by U(-18, 18) degrees), and a random channel permutation. As in
    mmdet, values are not clipped.
    """
    img = np.array(image, dtype=np.float32)
    if rng.integers(2):
        img += rng.uniform(-32.0, 32.0)
    contrast_first = bool(rng.integers(2))
    if contrast_first and rng.integers(2):
        img *= rng.uniform(0.5, 1.5)
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)  # float32: H in [0, 360), S in [0, 1]
    if rng.integers(2):
        hsv[..., 1] *= rng.uniform(0.5, 1.5)
    if rng.integers(2):
        hsv[..., 0] = np.mod(hsv[..., 0] + rng.uniform(-18.0, 18.0), 360.0)
    img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    if not contrast_first and rng.integers(2):
        img *= rng.uniform(0.5, 1.5)
    if rng.integers(2):
        img = img[..., rng.permutation(3)]
    return img


def grid_mask(
    images: np.ndarray, rng: np.random.Generator, ratio: float = 0.5, prob: float = 0.7
) -> np.ndarray:
    """MapTR's GridMask (``use_h``, ``use_w``, no rotation, ``mode=1``) on ``(N, C, H, W)``.

    With probability ``prob``, draws a grid period ``d`` in [2, H) and keeps only horizontal
    and vertical stripes of width ``l = clip(round(d * ratio), 1, d - 1)`` every ``d``
    pixels (the rest is zeroed), on a 1.5x larger canvas with random phase whose centre is
    cut out. One mask per call, shared by all images, as in the reference.
    """
    if rng.uniform() > prob:
        return images
    h, w = images.shape[-2:]
    hh, ww = int(1.5 * h), int(1.5 * w)
    d = int(rng.integers(2, h))
    stripe = min(max(int(d * ratio + 0.5), 1), d - 1)
    st_h, st_w = int(rng.integers(d)), int(rng.integers(d))

    def stripes(n: int, start: int) -> np.ndarray:
        idx = np.arange(n) - start
        return (idx >= 0) & (idx % d < stripe) & (idx // d < n // d)

    rows, cols = stripes(hh, st_h), stripes(ww, st_w)
    keep = rows[:, None] | cols[None, :]  # (hh, ww): mode 1 keeps the stripes
    top, left = (hh - h) // 2, (ww - w) // 2
    mask = keep[top : top + h, left : left + w].astype(images.dtype)
    return images * mask


def _small_rotation(rotvec: np.ndarray) -> np.ndarray:
    rot, _ = cv2.Rodrigues(np.asarray(rotvec, dtype=np.float64).reshape(3, 1))
    return rot


def perturb_extrinsics(
    T_camera_from_bev: np.ndarray,
    rng: np.random.Generator,
    sigma_translation: float,
    sigma_rotation: float,
) -> np.ndarray:
    """Add Gaussian noise to camera extrinsics ``(N, 4, 4)`` (as a camera-frame perturbation).

    Each camera gets its own rotation (a rotation vector with ``sigma_rotation`` radians per
    axis) and translation (``sigma_translation`` metres per axis), applied in its optical frame.
    """
    out = np.array(T_camera_from_bev, dtype=np.float64)
    for i in range(len(out)):
        delta = np.eye(4)
        delta[:3, :3] = _small_rotation(rng.normal(0.0, sigma_rotation, 3))
        delta[:3, 3] = rng.normal(0.0, sigma_translation, 3)
        out[i] = delta @ out[i]
    return out
