"""The one camera preprocessing of the network: image scaling, normalisation, padding and
the ``lidar2img`` projection.

Training (``maptr_ros.data.dataset``), the ``Predictor`` and every picture of projected
elements use these functions, so a camera image reaches the network the same way on every
path:

* ``lidar2img_matrix`` is the one projection rule: BEV points to pixels of an image resized from
  the size its camera matrix was calibrated at, ``diag(sx, sy, 1, 1) @ K @ T_camera_from_bev``
  with ``(sx, sy)`` the ratio of the two sizes (the reference's rule, which treats a pixel
  coordinate as scaling with the image from its corner). A camera's images therefore get the
  same ``lidar2img`` however they were decoded on the way (full size, or a JPEG decoded at a
  reduced size): only the calibrated size and the network's image size enter.
* ``PIXEL_MEAN`` and ``PIXEL_STD`` are the normalisation (the reference's, RGB, 0-255).
* Images are resized (``resize_image``) with the network's ``resize_filter``: ``bilinear``,
  the reference's (the official checkpoints were trained on it), or ``area``, which averages
  every source pixel when shrinking (what ``small`` and the older maptr_ros models were
  trained on). They are then normalised into ``(3, H, W)`` float32 and zero-padded at the
  bottom and right, which moves no pixel.
* A JPEG is decoded at a reduced size only by ``jpeg_reduction``'s rule, whose decode enters
  ``resize_image``'s chain: the dataset (the file decoded in full), the ``Predictor`` (any
  decoded image) and the node (a compressed message decoded reduced) give one camera image
  the same network input, exactly or within the DCT's rounding
  (``test/test_input_resolution.py``).

The random augmentations of training are in ``maptr_ros.data.augment``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

#: ImageNet statistics on the 0-255 scale, RGB, as the reference normalises its images.
PIXEL_MEAN: tuple[float, float, float] = (123.675, 116.28, 103.53)
PIXEL_STD: tuple[float, float, float] = (58.395, 57.12, 57.375)


@dataclass(frozen=True)
class CameraView:
    """One camera's image with its calibration: what the network needs of a camera.

    Attributes:
        image: ``(h, w, 3)`` uint8 RGB, at ``camera_size`` or any size of the same aspect (a
            JPEG decoded at a reduced size, say).
        intrinsics: ``(3, 3)`` camera matrix of images of ``camera_size``.
        T_camera_from_bev: ``(4, 4)`` BEV frame to the camera's optical frame.
        camera_size: ``(width, height)`` the camera matrix was calibrated at; None: the size
            of ``image``.
    """

    image: np.ndarray
    intrinsics: np.ndarray
    T_camera_from_bev: np.ndarray
    camera_size: tuple[int, int] | None = None

    @property
    def calibrated_size(self) -> tuple[int, int]:
        """``(width, height)`` the camera matrix refers to."""
        if self.camera_size is not None:
            return int(self.camera_size[0]), int(self.camera_size[1])
        return int(self.image.shape[1]), int(self.image.shape[0])


def fit_scale(camera_size: tuple[int, int], input_size: Sequence[int]) -> float:
    """The scale that fits a camera's ``(width, height)`` images into a network input
    ``(H, W)``, aspect kept (the images are then zero-padded to the input)."""
    return min(input_size[1] / camera_size[0], input_size[0] / camera_size[1])


def network_image_size(camera_size: tuple[int, int], input_size: Sequence[int]) -> tuple[int, int]:
    """``(width, height)`` a camera's images have in a network input ``(H, W)``: its
    calibrated size scaled by ``fit_scale``, so the same for every decode of its images."""
    return scaled_size(*camera_size, fit_scale(camera_size, input_size))


def scaled_size(width: int, height: int, scale: float) -> tuple[int, int]:
    """Size ``(width, height)`` of an image scaled by ``scale`` (rounded to whole pixels)."""
    return max(1, int(width * scale + 0.5)), max(1, int(height * scale + 0.5))


#: ``resize_image``'s filters.
RESIZE_FILTERS: tuple[str, ...] = ("bilinear", "area")
#: Bump when ``resize_image`` changes its pixels: cached images (``maptr_ros.data``) are keyed
#: by it, so that none predates the change.
RESIZE_VERSION = 2


def resize_image(
    image: np.ndarray, size: tuple[int, int], resize_filter: str = "area"
) -> np.ndarray:
    """Resize an image ``(H, W, C)`` to ``size`` = (width, height).

    ``bilinear``: OpenCV's bilinear filter, as the reference (mmcv's ``imresize``) resizes;
    the reference resizes the normalised float image, this the uint8 one before normalising:
    the same where the filter's taps fall on pixels (nano's 1/5), within half a grey level
    where they fall between them (tiny's 1/2). ``area``: the area filter when shrinking,
    bilinear when enlarging. A reduction by a ratio that is not a whole number is done as
    exact halvings (2 x 2 means) while the image stays at least twice the target and its
    sides even, then one area step: OpenCV's area filter at such ratios is several times
    slower than its halving (1600 x 900 to 192 x 108: about 5x), and the two differ by
    about a grey level on average on a noisy image (``test/test_preprocess.py``).
    """
    h, w = image.shape[:2]
    if tuple(size) == (w, h):
        return image
    if resize_filter not in RESIZE_FILTERS:
        msg = f"resize_filter must be one of {RESIZE_FILTERS}, got {resize_filter!r}"
        raise ValueError(msg)
    if resize_filter == "bilinear" or size[0] >= w:
        return cv2.resize(image, tuple(size), interpolation=cv2.INTER_LINEAR)
    for _ in range(_halvings((w, h), size)):
        w, h = w // 2, h // 2
        image = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
    if (w, h) == tuple(size):
        return image
    return cv2.resize(image, tuple(size), interpolation=cv2.INTER_AREA)


def _halvings(source_size: tuple[int, int], size: tuple[int, int]) -> int:
    """How many exact halvings ``resize_image``'s area filter does before its last step."""
    w, h = source_size
    if w % size[0] == 0 and h % size[1] == 0:  # a whole ratio: one box filter, no halvings
        return 0
    n = 0
    while w % 2 == h % 2 == 0 and w >= 2 * size[0] and h >= 2 * size[1]:
        w, h, n = w // 2, h // 2, n + 1
    return n


def scale_image(image: np.ndarray, scale: float) -> np.ndarray:
    """Resize an image ``(H, W, C)`` by ``scale`` (size rounded as ``scaled_size``)."""
    h, w = image.shape[:2]
    return resize_image(image, scaled_size(w, h, scale))


def jpeg_reduction(
    source_size: tuple[int, int], size: tuple[int, int], resize_filter: str = "area"
) -> int:
    """The JPEG decode reduction (8, 4, 2, else 1) of a ``source_size`` image bound for
    ``size`` (both ``(width, height)``) after which ``resize_image`` gives what it gives from
    the full decode (within the DCT's rounding): the reduced decode enters its chain.

    libjpeg's DCT-scaled decode at 1/r is (nearly: exactly at 1/8, the blocks' DC terms) the
    mean of r x r blocks, so it may only stand in for steps of ``resize_image``'s chain that
    are such means: its exact halvings (area, a ratio that is not whole), a factor of a
    whole-ratio box (area), or bilinear at exactly 1/2 (whose taps average 2 x 2). The source
    sides must divide by r, so the decode has no partial last row or column. A coarser
    decode followed by a resize to ``size`` (what this returned before) blurs and shifts the
    picture: 2.3 grey levels from the full decode, 1600 x 900 to 192 x 108
    (``scripts/resolution_gap.py``).
    """
    w, h = source_size
    if size[0] >= w or size[1] >= h:
        return 1
    if resize_filter == "bilinear":
        exact_half = (w, h) == (2 * size[0], 2 * size[1])
        return 2 if exact_half else 1
    if w % size[0] == 0 and h % size[1] == 0:
        kx, ky = w // size[0], h // size[1]
        return next((r for r in (8, 4, 2) if kx % r == 0 and ky % r == 0), 1)
    return 2 ** min(_halvings(source_size, size), 3)


def reduced_size(source_size: tuple[int, int], reduction: int) -> tuple[int, int]:
    """``(width, height)`` of a ``source_size`` JPEG decoded at ``1 / reduction`` (libjpeg
    rounds up)."""
    return -(-source_size[0] // reduction), -(-source_size[1] // reduction)


def lidar2img_matrix(
    intrinsics: np.ndarray,
    T_camera_from_bev: np.ndarray,
    camera_size: tuple[int, int] | None = None,
    image_size: tuple[int, int] | None = None,
) -> np.ndarray:
    """``lidar2img`` ``(4, 4)``: BEV points to pixels of a camera's image.

    Args:
        intrinsics: the camera matrix ``(3, 3)`` of images of ``camera_size``.
        T_camera_from_bev: ``(4, 4)`` BEV frame to the camera's optical frame.
        camera_size: ``(width, height)`` the camera matrix was calibrated at.
        image_size: ``(width, height)`` of the image the pixels are in, resized from
            ``camera_size``. Give both sizes or neither (then the image is the calibrated one).

    The per-axis factors are the exact ratios of the sizes, so rounding a scaled size to
    whole pixels costs no accuracy. Pixels are ``(u, v) = (p[0] / p[2], p[1] / p[2])`` for
    ``p = lidar2img @ [x, y, z, 1]``; ``p[2]`` is the depth along the optical axis.
    """
    if (camera_size is None) != (image_size is None):
        msg = "lidar2img_matrix needs both camera_size and image_size, or neither"
        raise ValueError(msg)
    k4 = np.eye(4)
    k4[:3, :3] = intrinsics
    if camera_size is None or image_size is None:
        return k4 @ T_camera_from_bev
    sx, sy = image_size[0] / camera_size[0], image_size[1] / camera_size[1]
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
    resize_filter: str = "area",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Network inputs of one camera set, prepared exactly as ``MapDataset`` prepares them.

    Args:
        images: per camera an RGB uint8 image ``(H, W, 3)`` at the resolution ``intrinsics``
            refer to, or None for a missing camera (its input is zero, its mask False).
        intrinsics: ``(3, 3)`` per camera.
        T_camera_from_bev: ``(4, 4)`` per camera.
        image_scale, pad_divisor, mean, std, image_size, resize_filter: as the dataset's
            (``image_size``, (width, height), overrides ``image_scale``).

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
        resized.append(None if img is None else resize_image(img, size, resize_filter))
        lidar2img.append(lidar2img_matrix(k, np.asarray(t, dtype=np.float64), (w, h), size))
    batch = normalized_batch(resized, pad_divisor, mean, std)
    mask = np.array([im is not None for im in resized])
    return batch, np.stack(lidar2img).astype(np.float32), mask


def camera_set_inputs(
    views: Mapping[str, CameraView],
    camera_names: Sequence[str],
    input_size: Sequence[int],
    mean: Sequence[float] = PIXEL_MEAN,
    std: Sequence[float] = PIXEL_STD,
    resize_filter: str = "area",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Network inputs of one camera set, each camera fitted into the input.

    Args:
        views: the cameras that have an image, by name (a subset of ``camera_names``).
        camera_names: the network's cameras, in input order.
        input_size: the network's padded input ``(H, W)``.
        mean, std: the normalisation (the network config's).
        resize_filter: ``resize_image``'s filter (the network config's).

    Returns:
        images ``(N_cam, 3, H, W)`` float32 (normalised, zero where a camera is missing),
        lidar2img ``(N_cam, 4, 4)`` float32 (identity where missing) and camera_mask
        ``(N_cam,)`` bool.
    """
    in_h, in_w = int(input_size[0]), int(input_size[1])
    n = len(camera_names)
    images = np.zeros((n, 3, in_h, in_w), dtype=np.float32)
    lidar2img = np.tile(np.eye(4, dtype=np.float32), (n, 1, 1))
    mask = np.zeros(n, dtype=bool)
    for i, name in enumerate(camera_names):
        view = views.get(name)
        if view is None:
            continue
        camera_size = view.calibrated_size
        size = network_image_size(camera_size, (in_h, in_w))
        scaled = resize_image(view.image, size, resize_filter)
        sh, sw = min(scaled.shape[0], in_h), min(scaled.shape[1], in_w)
        _normalize_into(scaled[:sh, :sw], images[i, :, :sh, :sw], mean, std)
        lidar2img[i] = lidar2img_matrix(view.intrinsics, view.T_camera_from_bev, camera_size, size)
        mask[i] = True
    return images, lidar2img, mask
