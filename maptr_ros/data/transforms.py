"""Image and calibration transforms of the training and evaluation pipeline.

The deterministic steps (``scale_image``, ``scaled_projection``, ``normalize_image``,
``pad_images``) are shared with inference: the predictor must prepare camera images exactly as
the dataset does. The random ones are the reference's augmentations (``photometric_distortion``
as in mmdet's ``PhotoMetricDistortion``, ``grid_mask`` as MapTR's ``GridMask``) and two of this
project's (``perturb_extrinsics``, camera dropout in the dataset).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

#: The reference's normalisation (RGB, 0-255 scale).
PIXEL_MEAN: tuple[float, float, float] = (123.675, 116.28, 103.53)
PIXEL_STD: tuple[float, float, float] = (58.395, 57.12, 57.375)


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


def scaled_size(width: int, height: int, scale: float) -> tuple[int, int]:
    """Size ``(width, height)`` of an image scaled by ``scale`` (rounded to whole pixels)."""
    return max(1, int(width * scale + 0.5)), max(1, int(height * scale + 0.5))


def resize_image(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize an image ``(H, W, C)`` to ``size`` = (width, height) (area filter to shrink)."""
    h, w = image.shape[:2]
    if tuple(size) == (w, h):
        return image
    interp = cv2.INTER_AREA if size[0] < w else cv2.INTER_LINEAR
    return cv2.resize(image, tuple(size), interpolation=interp)


def scale_image(image: np.ndarray, scale: float) -> np.ndarray:
    """Resize an image ``(H, W, C)`` by ``scale`` (size rounded as ``scaled_size``)."""
    h, w = image.shape[:2]
    return resize_image(image, scaled_size(w, h, scale))


def scaled_projection(
    intrinsics: np.ndarray,
    T_camera_from_bev: np.ndarray,
    full_size: tuple[int, int],
    scaled: tuple[int, int],
) -> np.ndarray:
    """``lidar2img`` ``(4, 4)``: BEV points to pixels of an image resized to ``scaled``.

    ``full_size`` and ``scaled`` are ``(width, height)``; the per-axis factors are the exact
    ratios of the sizes, so rounding the scaled size to whole pixels costs no accuracy.
    """
    k4 = np.eye(4)
    k4[:3, :3] = intrinsics
    sx, sy = scaled[0] / full_size[0], scaled[1] / full_size[1]
    return np.diag([sx, sy, 1.0, 1.0]) @ k4 @ T_camera_from_bev


def normalize_image(
    image: np.ndarray,
    mean: Sequence[float] = PIXEL_MEAN,
    std: Sequence[float] = PIXEL_STD,
) -> np.ndarray:
    """RGB image ``(H, W, 3)`` (0-255) to a normalised float32 ``(3, H, W)`` array."""
    out = np.empty((3, *image.shape[:2]), dtype=np.float32)
    _normalize_into(image, out, mean, std)
    return out


def _normalize_into(
    image: np.ndarray, out: np.ndarray, mean: Sequence[float], std: Sequence[float]
) -> None:
    # Subtracting straight into the (3, h, w) slot avoids a float copy and a transpose copy.
    chw = np.asarray(image).transpose(2, 0, 1)
    np.subtract(chw, np.float32(mean)[:, None, None], out=out, dtype=np.float32, casting="unsafe")
    out *= (1.0 / np.float32(std))[:, None, None]


def normalized_batch(
    images: Sequence[np.ndarray | None],
    divisor: int = 32,
    mean: Sequence[float] = PIXEL_MEAN,
    std: Sequence[float] = PIXEL_STD,
) -> np.ndarray:
    """Normalise RGB images ``(h, w, 3)`` (0-255) into one zero-padded ``(N, 3, H, W)`` array.

    ``H`` and ``W`` are the largest sizes rounded up to multiples of ``divisor``; padding is
    at the bottom and right (it moves no pixel, so projections stay valid). None entries
    (missing cameras) stay zero.
    """
    present = [im for im in images if im is not None]
    h = max(im.shape[0] for im in present)
    w = max(im.shape[1] for im in present)
    ph, pw = padded_size(h, w, divisor)
    out = np.zeros((len(images), 3, ph, pw), dtype=np.float32)
    for i, im in enumerate(images):
        if im is not None:
            _normalize_into(im, out[i, :, : im.shape[0], : im.shape[1]], mean, std)
    return out


def padded_size(height: int, width: int, divisor: int) -> tuple[int, int]:
    """``(height, width)`` rounded up to multiples of ``divisor``."""
    return -(-height // divisor) * divisor, -(-width // divisor) * divisor


def pad_images(images: Sequence[np.ndarray], divisor: int = 32) -> np.ndarray:
    """Stack images ``(3, h, w)`` into ``(N, 3, H, W)``, zero-padded at the bottom and right.

    ``H`` and ``W`` are the largest sizes rounded up to multiples of ``divisor``. Padding at
    the bottom and right moves no pixel, so projections stay valid.
    """
    h = max(im.shape[1] for im in images)
    w = max(im.shape[2] for im in images)
    ph, pw = padded_size(h, w, divisor)
    out = np.zeros((len(images), images[0].shape[0], ph, pw), dtype=np.float32)
    for i, im in enumerate(images):
        out[i, :, : im.shape[1], : im.shape[2]] = im
    return out


def prepare_inputs(
    images: Sequence[np.ndarray | None],
    intrinsics: Sequence[np.ndarray],
    T_camera_from_bev: Sequence[np.ndarray],
    image_scale: float = 0.2,
    pad_divisor: int = 32,
    mean: Sequence[float] = PIXEL_MEAN,
    std: Sequence[float] = PIXEL_STD,
    image_size: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Network inputs of one camera set, prepared exactly as ``MapDataset`` prepares them.

    Args:
        images: per camera an RGB uint8 image ``(H, W, 3)`` at the resolution ``intrinsics``
            refer to, or None for a missing camera (its input is zero, its mask False).
        intrinsics: ``(3, 3)`` per camera.
        T_camera_from_bev: ``(4, 4)`` per camera.
        image_scale, pad_divisor, mean, std, image_size: as the dataset's (``image_size``,
            (width, height), overrides ``image_scale``).

    Returns:
        images ``(N, 3, H, W)`` float32, lidar2img ``(N, 4, 4)`` float32 and camera_mask
        ``(N,)`` bool. A missing camera's lidar2img assumes its image has the size of the
        first present one.
    """
    present = [im for im in images if im is not None]
    if not present:
        msg = "prepare_inputs needs at least one camera image"
        raise ValueError(msg)
    ref_h, ref_w = present[0].shape[:2]
    resized, lidar2img = [], []
    for img, k, t in zip(images, intrinsics, T_camera_from_bev, strict=True):
        h, w = img.shape[:2] if img is not None else (ref_h, ref_w)
        size = tuple(image_size) if image_size is not None else scaled_size(w, h, image_scale)
        resized.append(None if img is None else resize_image(img, size))
        lidar2img.append(scaled_projection(k, np.asarray(t, dtype=np.float64), (w, h), size))
    batch = normalized_batch(resized, pad_divisor, mean, std)
    mask = np.array([im is not None for im in resized])
    return batch, np.stack(lidar2img).astype(np.float32), mask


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
