"""How fast ``maptr-bag dataset`` writes samples from six 1600 x 900 JPEG cameras.

Writes a bag of a straight drive (``/tf`` at 50 Hz, six cameras at 10 Hz with JPEGs of about
nuScenes' size, ``camera_info``) and the straight-road Lanelet2 map of the tests, then times
``write_dataset`` at 2 Hz end to end (map, both reads of the bag, ground-truth check, images,
tables). Usage: ``python scripts/bench_bag_dataset.py [--seconds 20] [--work DIR]``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))

from test_lanelet2_dataset import ORIGIN, straight_road_map

from maptr_ros.bag.convert import camera_info_msg, transform_msg
from maptr_ros.bag.dataset import DatasetOptions, write_dataset
from maptr_ros.bag.io import BagWriter
from maptr_ros.camera.nuscenes_rig import CAMERA_NAMES, NUSCENES_CAMERAS
from maptr_ros.frames import planar_transform
from maptr_ros.ros.messages import ns_to_stamp


def jpegs(count: int, rng: np.random.Generator) -> list[bytes]:
    """Street-like 1600 x 900 JPEGs (shading, edges, grain), about 300 KB (nuScenes': 200)."""
    out = []
    for _ in range(count):
        low = rng.uniform(40, 200, (9, 16, 3)).astype(np.float32)
        img = cv2.resize(low, (1600, 900), interpolation=cv2.INTER_CUBIC)
        for _ in range(60):
            p = rng.integers(0, [1600, 900], 2)
            q = p + rng.integers(-300, 300, 2)
            color = tuple(float(v) for v in rng.uniform(0, 255, 3))
            width = int(rng.integers(1, 6))
            cv2.line(img, tuple(int(v) for v in p), tuple(int(v) for v in q), color, width)
        img += rng.normal(0, 6, img.shape).astype(np.float32)
        pixels = np.clip(img, 0, 255).astype(np.uint8)
        _, buf = cv2.imencode(".jpg", pixels, [cv2.IMWRITE_JPEG_QUALITY, 88])
        out.append(buf.tobytes())
    return out


def write_bag(path: Path, seconds: float) -> int:
    from sensor_msgs.msg import CompressedImage
    from std_msgs.msg import Header
    from tf2_msgs.msg import TFMessage

    images = jpegs(12, np.random.default_rng(0))
    t0 = 1_700_000_000 * 10**9
    with BagWriter(path) as bag:
        static = [
            transform_msg(NUSCENES_CAMERAS[c].T_base_from_sensor, "base_link", c, ns_to_stamp(t0))
            for c in CAMERA_NAMES
        ]
        bag.write("/tf_static", TFMessage(transforms=static), t0)
        n = 0
        for tick in range(int(seconds * 50) + 1):
            t = t0 + tick * 20_000_000
            T = planar_transform(20.0 + 8.0 * tick / 50, -1.75, 0.0)
            bag.write("/tf", TFMessage(transforms=[transform_msg(T, "map", "base_link",
                                                                 ns_to_stamp(t))]), t)  # fmt: skip
            if tick % 5:
                continue
            for i, cam in enumerate(CAMERA_NAMES):
                header = Header(stamp=ns_to_stamp(t), frame_id=cam)
                info = camera_info_msg(NUSCENES_CAMERAS[cam].camera_matrix, 1600, 900, header)
                bag.write(f"/{cam}/camera_info", info, t)
                data = images[(n + i) % len(images)]
                msg = CompressedImage(header=header, format="jpeg", data=data)
                bag.write(f"/{cam}/image_raw/compressed", msg, t)
            n += 1
    return int(np.mean([len(b) for b in images]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="length of the drive")
    parser.add_argument("--work", help="folder for the bag and dataset (default: a temp dir)")
    args = parser.parse_args()
    work = Path(args.work or tempfile.mkdtemp(prefix="bench-bag-dataset-"))
    work.mkdir(parents=True, exist_ok=True)
    bag = work / "drive"
    shutil.rmtree(bag, ignore_errors=True)
    size = write_bag(bag, args.seconds)
    road = straight_road_map(work / "road.osm")
    out = work / "ds"
    shutil.rmtree(out, ignore_errors=True)
    start = time.perf_counter()
    summary = write_dataset([bag], road, out, DatasetOptions(origin=ORIGIN), progress=False)
    elapsed = time.perf_counter() - start
    print(summary.format())
    print(
        f"{summary.samples} samples of six 1600x900 JPEGs (mean {size / 1e3:.0f} KB) in "
        f"{elapsed:.2f} s: {summary.samples / elapsed:.1f} samples/s"
    )
    if not args.work:
        shutil.rmtree(work)
    return 0


if __name__ == "__main__":
    sys.exit(main())
