"""A disk cache of scaled camera images.

Decoding 1600x900 JPEGs every epoch is the bottleneck of training on few cores, and the network
only sees them scaled (0.2 by default: 320x180). Each image is decoded once, resized with
``maptr_ros.data.transforms.resize_image`` and stored as a lossless PNG (or ``.npy``) under
the cache folder, keyed by the source file's path, size and modification time and the
target size.

The default folder is ``$MAPTR_CACHE/images`` or, without that variable,
``~/.cache/maptr_ros/images``. Writes are atomic, so data-loader workers can share it.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np

from maptr_ros.data.transforms import resize_image

CACHE_ENV = "MAPTR_CACHE"
FORMATS = ("png", "npy")


def default_cache_dir() -> Path:
    """``$MAPTR_CACHE/images``, else ``~/.cache/maptr_ros/images``."""
    root = os.environ.get(CACHE_ENV)
    base = Path(root) if root else Path.home() / ".cache" / "maptr_ros"
    return base / "images"


def read_rgb(path: str | Path) -> np.ndarray:
    """Decode an image file to RGB uint8 ``(H, W, 3)``; raises FileNotFoundError if unreadable."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        msg = f"cannot read image {path}"
        raise FileNotFoundError(msg)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _checked(img: np.ndarray, path: Path, source_size: tuple[int, int] | None) -> np.ndarray:
    if source_size is not None and (img.shape[1], img.shape[0]) != tuple(source_size):
        msg = (
            f"image {path} is {img.shape[1]}x{img.shape[0]}, but its record says "
            f"{source_size[0]}x{source_size[1]}"
        )
        raise ValueError(msg)
    return img


class ImageCache:
    """Scaled RGB images, decoded once and kept on disk.

    Args:
        cache_dir: the cache folder (``default_cache_dir()`` when None).
        fmt: ``png`` (lossless, about half the size) or ``npy`` (fastest to read).
        enabled: False reads and scales every time (no files written).
    """

    def __init__(
        self, cache_dir: str | Path | None = None, fmt: str = "png", enabled: bool = True
    ) -> None:
        if fmt not in FORMATS:
            msg = f"unknown image cache format {fmt!r}; expected one of {', '.join(FORMATS)}"
            raise ValueError(msg)
        self.cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        self.fmt = fmt
        self.enabled = enabled
        self.hits = 0
        self.misses = 0

    def _key_path(self, path: Path, size: tuple[int, int]) -> Path:
        st = path.stat()
        key = f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}|{size[0]}x{size[1]}"
        digest = hashlib.sha1(key.encode()).hexdigest()
        return self.cache_dir / digest[:2] / f"{digest}.{self.fmt}"

    def load(
        self,
        path: str | Path,
        size: tuple[int, int],
        source_size: tuple[int, int] | None = None,
    ) -> np.ndarray:
        """The image at ``path`` resized to ``size`` = (w, h): RGB uint8 ``(h, w, 3)``.

        ``source_size`` (w, h), when given, is checked against the decoded file (on a cache
        miss), since projections are scaled from it: a mismatch raises ``ValueError``.
        """
        path = Path(path)
        if not path.is_file():
            msg = f"image not found: {path}"
            raise FileNotFoundError(msg)
        if not self.enabled:
            return resize_image(_checked(read_rgb(path), path, source_size), size)
        cached = self._key_path(path, size)
        if cached.is_file():
            img = self._read(cached)
            if img is not None:
                self.hits += 1
                return img
        self.misses += 1
        img = resize_image(_checked(read_rgb(path), path, source_size), size)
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
