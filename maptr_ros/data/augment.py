"""The random augmentations of training samples.

The reference's (``photometric_distortion`` as in mmdet's ``PhotoMetricDistortion``,
``grid_mask`` as MapTR's ``GridMask``) and this project's: ``perturb_extrinsics``, camera
dropout in the dataset, and the camera appearance of ``camera_source_image`` and
``camera_appearance`` (what other cameras deliver: source resolution, JPEG quality, blur,
exposure, white balance, sensor noise). The deterministic preprocessing they follow is the
network's own, in ``maptr_ros.camera.preprocess``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np

from maptr_ros.camera.preprocess import jpeg_reduction, resize_image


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
        source_resolution_prob: probability that an image is made again from its file as a
            camera of another resolution delivers it (``camera_source_image``): decoded at a
            random DCT reduction, area-averaged to a random width in ``source_width_range``
            (log-uniform)
            (never above the file's, nor below the network's), JPEG-encoded at a random
            quality in ``jpeg_quality_range``, then decoded and resized as the node does.
        source_width_range: the simulated cameras' widths, pixels (height: the aspect kept).
        jpeg_prob: probability that an image not made by ``source_resolution_prob`` is
            JPEG-encoded again at the network's size, quality in ``jpeg_quality_range``.
        jpeg_quality_range: JPEG qualities drawn from, both ends included.
        blur_prob, blur_sigma_range: probability and sigma (network pixels) of a Gaussian blur
            (soft optics, focus).
        exposure_prob, exposure_range: probability and range, in stops, of an exposure change
            (linear light times ``2 ** ev``, on a 2.2 gamma).
        white_balance_prob, white_balance_range: probability and range of the log gains of
            red and blue against green (linear light; 0.15: gains of 0.86 to 1.16).
        noise_prob, noise_sigma_range: probability and sigma (grey levels) of Gaussian sensor
            noise.

    The camera-appearance fields are off by default, and draw no random numbers while off,
    so configs without them augment exactly as before. ``CAMERA_ROBUST`` turns them on.
    """

    photometric: bool = True
    gridmask: bool = True
    gridmask_prob: float = 0.7
    extrinsic_noise_translation: float = 0.0
    extrinsic_noise_rotation: float = 0.0
    camera_dropout: float = 0.0
    source_resolution_prob: float = 0.0
    source_width_range: tuple[int, int] = (320, 1600)
    jpeg_prob: float = 0.0
    jpeg_quality_range: tuple[int, int] = (60, 95)
    blur_prob: float = 0.0
    blur_sigma_range: tuple[float, float] = (0.3, 1.0)
    exposure_prob: float = 0.0
    exposure_range: tuple[float, float] = (-0.7, 0.7)
    white_balance_prob: float = 0.0
    white_balance_range: float = 0.15
    noise_prob: float = 0.0
    noise_sigma_range: tuple[float, float] = (0.5, 4.0)

    @property
    def camera_appearance(self) -> bool:
        """True when any camera-appearance augmentation is on."""
        probs = (self.jpeg_prob, self.blur_prob, self.exposure_prob, self.white_balance_prob,
                 self.noise_prob)  # fmt: skip
        return any(p > 0 for p in probs)


#: The robust fine-tune's augmentations (issue #45; ``maptr-train --camera-robust``): the
#: defaults plus every camera-appearance augmentation.
CAMERA_ROBUST = replace(
    AugmentConfig(),
    source_resolution_prob=0.5,
    jpeg_prob=0.5,
    blur_prob=0.3,
    exposure_prob=0.5,
    white_balance_prob=0.5,
    noise_prob=0.3,
)

#: Decodes an image file at a JPEG reduction (1, 2, 4 or 8) to ``(h, w, 3)`` uint8 RGB.
Decoder = Callable[[int], np.ndarray]


def _jpeg(image: np.ndarray, quality: int, reduction: int = 1) -> np.ndarray:
    """RGB uint8 image through a JPEG of ``quality``, decoded at ``1 / reduction``."""
    ok, buf = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # OpenCV encodes any uint8 image; kept for its contract
        msg = "JPEG encoding failed"
        raise RuntimeError(msg)
    flags = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2,
             4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}  # fmt: skip
    return cv2.imdecode(buf, flags[reduction])[..., ::-1]


def camera_source_image(
    decode: Decoder,
    source_size: tuple[int, int],
    size: tuple[int, int],
    rng: np.random.Generator,
    config: AugmentConfig,
    resize_filter: str = "area",
) -> np.ndarray:
    """The network image ``(h, w, 3)`` uint8 at ``size`` (w, h) of a camera of a random
    resolution looking where the ``source_size`` (w, h) file's camera looks.

    The file is decoded at a random DCT reduction that keeps at least the camera's size
    (``decode(r)``), area-averaged to the camera's size (what a sensor of bigger pixels
    integrates), JPEG-encoded at a random quality, and then prepared as the node prepares a
    compressed image (``jpeg_reduction``, ``resize_image``). The projection is unchanged:
    the camera sees the same field of view.
    """
    src_w, src_h = source_size
    lo = max(size[0], min(config.source_width_range[0], src_w))
    hi = max(lo, min(config.source_width_range[1], src_w))
    cam_w = round(float(np.exp(rng.uniform(np.log(lo), np.log(hi)))))  # log-uniform: a scale
    cam_size = (cam_w, max(size[1], round(cam_w * src_h / src_w)))
    reductions = [r for r in (1, 2, 4) if src_w % r == src_h % r == 0]
    reductions = [r for r in reductions if src_w // r >= cam_size[0] and src_h // r >= cam_size[1]]
    reduction = reductions[int(rng.integers(len(reductions)))]
    camera = resize_image(decode(reduction), cam_size, "area")
    quality = int(rng.integers(config.jpeg_quality_range[0], config.jpeg_quality_range[1] + 1))
    delivered = _jpeg(camera, quality, jpeg_reduction(cam_size, size, resize_filter))
    return resize_image(np.ascontiguousarray(delivered), size, resize_filter)


def _gamma_lut(gain: np.ndarray) -> np.ndarray:
    """``(256, 3)`` uint8 lookup: each channel's linear light (2.2 gamma) times its gain."""
    levels = (np.arange(256, dtype=np.float64) / 255.0)[:, None] ** 2.2
    out = (np.clip(levels * gain[None, :], 0.0, 1.0) ** (1 / 2.2)) * 255.0
    return np.rint(out).astype(np.uint8)


def camera_appearance(
    image: np.ndarray, rng: np.random.Generator, config: AugmentConfig, jpeg: bool = True
) -> np.ndarray:
    """A network image ``(h, w, 3)`` uint8 RGB as another camera would show it: JPEG at
    another quality (``jpeg``: not when ``camera_source_image`` made it), blur, exposure,
    white balance and sensor noise, each with its probability, in that order. Same shape and
    dtype; a step whose probability is 0 draws nothing from ``rng``."""
    cfg = config
    out = np.ascontiguousarray(image)
    if jpeg and cfg.jpeg_prob > 0 and rng.uniform() < cfg.jpeg_prob:
        q = int(rng.integers(cfg.jpeg_quality_range[0], cfg.jpeg_quality_range[1] + 1))
        out = np.ascontiguousarray(_jpeg(out, q))
    if cfg.blur_prob > 0 and rng.uniform() < cfg.blur_prob:
        sigma = float(rng.uniform(*cfg.blur_sigma_range))
        out = cv2.GaussianBlur(out, (0, 0), sigma)
    gain = np.ones(3)
    if cfg.exposure_prob > 0 and rng.uniform() < cfg.exposure_prob:
        gain *= 2.0 ** rng.uniform(*cfg.exposure_range)
    if cfg.white_balance_prob > 0 and rng.uniform() < cfg.white_balance_prob:
        r = cfg.white_balance_range
        gain[[0, 2]] *= np.exp(rng.uniform(-r, r, 2))
    if not np.all(gain == 1.0):
        lut = _gamma_lut(gain)
        out = np.stack([lut[out[..., c], c] for c in range(3)], axis=-1)
    if cfg.noise_prob > 0 and rng.uniform() < cfg.noise_prob:
        sigma = float(rng.uniform(*cfg.noise_sigma_range))
        noisy = out + rng.normal(0.0, sigma, out.shape)
        out = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return out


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
