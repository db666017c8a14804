"""A disk cache of scaled camera images.

Decoding 1600x900 JPEGs every epoch is the bottleneck of training on few cores, and the network
only sees them scaled (0.2 by default: 320x180). Each image is decoded once, resized with
``maptr_ros.camera.preprocess.resize_image`` and stored as a lossless PNG (or ``.npy``) under
the cache folder, keyed by the source file's path, size and modification time and the
target size.

The default folder is ``images`` under ``default_cache_root()`` (``$MAPTR_CACHE``, else
``~/.cache/maptr_ros``). Writes are atomic, so data-loader workers can share it.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np

from maptr_ros.camera.preprocess import RESIZE_VERSION, jpeg_reduction, resize_image
from maptr_ros.data.errors import DatasetFileError

CACHE_ENV = "MAPTR_CACHE"
FORMATS = ("png", "npy")


def default_cache_root() -> Path:
    """``$MAPTR_CACHE``, else ``~/.cache/maptr_ros``: where the data caches live."""
    root = os.environ.get(CACHE_ENV)
    return Path(root) if root else Path.home() / ".cache" / "maptr_ros"


def default_cache_dir() -> Path:
    """The default image cache folder, ``default_cache_root() / "images"``."""
    return default_cache_root() / "images"


_REDUCED = {
    2: cv2.IMREAD_REDUCED_COLOR_2,
    4: cv2.IMREAD_REDUCED_COLOR_4,
    8: cv2.IMREAD_REDUCED_COLOR_8,
}


def read_rgb(path: str | Path, reduction: int = 1) -> np.ndarray:
    """Decode an image file to RGB uint8 ``(H, W, 3)``; raises FileNotFoundError if unreadable.

    ``reduction`` 2, 4 or 8 decodes a JPEG directly at that fraction of its size (libjpeg's
    DCT scaling: much faster, sizes rounded up).
    """
    img = cv2.imread(str(path), _REDUCED.get(reduction, cv2.IMREAD_COLOR))
    if img is None:
        msg = f"cannot read image {path}"
        raise DatasetFileError(msg)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_scaled(
    path: Path,
    size: tuple[int, int],
    source_size: tuple[int, int] | None = None,
    fast_jpeg: bool = False,
    resize_filter: str = "area",
) -> np.ndarray:
    """Decode an image and resize it to ``size`` (w, h) with ``resize_filter``
    (``maptr_ros.camera.preprocess.resize_image``): RGB uint8 ``(h, w, 3)``.

    With ``source_size`` (w, h, as recorded) the decoded size is checked against the record
    (projections are scaled from it): a mismatch raises ``ValueError``. With ``fast_jpeg``
    too, a JPEG is decoded at a reduced size where that still leaves at least ``size``
    (the reduction enters ``resize_image``'s chain: the pixels are the full decode's within
    the DCT's rounding; 1600x900 -> 192x108 decodes at 1/4, about 2.4x faster).
    """
    is_jpeg = path.suffix.lower() in (".jpg", ".jpeg")
    use_r = fast_jpeg and source_size is not None and is_jpeg
    r = jpeg_reduction(source_size, size, resize_filter) if use_r else 1
    img = read_rgb(path, r)
    if source_size is not None:
        expected = (-(-source_size[0] // r), -(-source_size[1] // r))
        if (img.shape[1], img.shape[0]) != expected:
            msg = (
                f"image {path} is {img.shape[1] * r}x{img.shape[0] * r}, but its record says "
                f"{source_size[0]}x{source_size[1]}"
            )
            raise ValueError(msg)
    return resize_image(img, size, resize_filter)


class ImageCache:
    """Scaled RGB images, decoded once and kept on disk.

    Args:
        cache_dir: the cache folder (``default_cache_dir()`` when None).
        fmt: ``png`` (lossless, about half the size) or ``npy`` (fastest to read).
        enabled: False reads and scales every time (no files written).
        fast_jpeg: decode JPEGs at a reduced size when the target allows (``read_scaled``).
    """

    def __init__(
        self,
        cache_dir: str | Path | None = None,
        fmt: str = "png",
        enabled: bool = True,
        fast_jpeg: bool = False,
    ) -> None:
        if fmt not in FORMATS:
            msg = f"unknown image cache format {fmt!r}; expected one of {', '.join(FORMATS)}"
            raise ValueError(msg)
        self.cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        self.fmt = fmt
        self.enabled = enabled
        self.fast_jpeg = fast_jpeg
        self.hits = 0
        self.misses = 0

    def _key_path(self, path: Path, size: tuple[int, int], resize_filter: str) -> Path:
        st = path.stat()
        mode = "fast-chain" if self.fast_jpeg else "full"  # fast-chain: jpeg_reduction's rule
        key = f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}|{size[0]}x{size[1]}|{mode}"
        key += f"|{resize_filter}|{RESIZE_VERSION}"
        digest = hashlib.sha1(key.encode()).hexdigest()
        return self.cache_dir / digest[:2] / f"{digest}.{self.fmt}"

    def load(
        self,
        path: str | Path,
        size: tuple[int, int],
        source_size: tuple[int, int] | None = None,
        resize_filter: str = "area",
    ) -> np.ndarray:
        """The image at ``path`` resized to ``size`` = (w, h) with ``resize_filter``: RGB
        uint8 ``(h, w, 3)``.

        ``source_size`` (w, h, the recorded size), when given, allows a faster reduced JPEG
        decode and is checked against the file on a cache miss (see ``read_scaled``).
        """
        path = Path(path)
        if not path.is_file():
            msg = f"image not found: {path}"
            raise DatasetFileError(msg)
        if not self.enabled:
            return read_scaled(path, size, source_size, self.fast_jpeg, resize_filter)
        cached = self._key_path(path, size, resize_filter)
        if cached.is_file():
            img = self._read(cached)
            if img is not None:
                self.hits += 1
                return img
        self.misses += 1
        img = read_scaled(path, size, source_size, self.fast_jpeg, resize_filter)
        self._write(cached, img)
        return img

    def _read(self, cached: Path) -> np.ndarray | None:
        if self.fmt == "npy":
            try:
                return np.load(cached)
            except (OSError, ValueError):
                return None
        img = cv2.imread(str(cached), cv2.IMREAD_COLOR)
        return None if img is None else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def _write(self, cached: Path, img: np.ndarray) -> None:
        cached.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=cached.parent, suffix=f".tmp.{self.fmt}")
        os.close(fd)
        try:
            if self.fmt == "npy":
                with open(tmp, "wb") as f:
                    np.save(f, img)
            else:
                bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
                cv2.imwrite(tmp, bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
            os.replace(tmp, cached)
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)
