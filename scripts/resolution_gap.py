"""Where the shipped model's 1600 x 900 vs 320 x 180 gap comes from: the network input of the
same synthetic key frames along each image path, compared with what training saw.

Renders key frames of one scene (``maptr-synth``'s renderer, the same seed and scene) at
image scales 1.0, 0.5 and 0.2, JPEG-encodes them as ``maptr-synth`` does, and prepares each
camera's network image (``(H, W, 3)`` before normalisation, the network config's size and
filter) along these paths:

* ``dataset``: the file decoded in full and resized (``MapDataset``, ``maptr-eval``);
* ``predictor``: the decoded image handed to the ``Predictor`` (``camera_set_inputs``);
* ``node``: the JPEG decoded at the node's reduced size (``CameraInput``), then the Predictor;
* ``camera``: the full render area-averaged to the source size and JPEG-encoded there (what a
  camera of that resolution delivers), then the dataset path.

Each is compared with ``render@0.2`` through the dataset path (what the training saw):
mean absolute difference in grey levels (0-255) and PSNR, per camera and over all. The
``pre-jpeg`` rows leave the JPEG step out, to separate the renderer's content from the
compression.

    python scripts/resolution_gap.py --seed 9101 --scene 0 --frames 0 20 --json OUT.json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from maptr_ros.camera.preprocess import (
    PIXEL_MEAN,
    PIXEL_STD,
    CameraView,
    camera_set_inputs,
    jpeg_reduction,
    network_image_size,
    resize_image,
)
from maptr_ros.data.image_cache import read_rgb, read_scaled
from maptr_ros.data.synth.camera_renderer import SceneRenderer
from maptr_ros.data.synth.config import SynthConfig
from maptr_ros.data.synth.lighting import scene_lighting
from maptr_ros.data.synth.writer import plan_scene

FULL = (1600, 900)


def render(seed: int, scene: int, frames: list[int], scale: float) -> list[dict]:
    """RGB uint8 images per camera of the key frames, rendered at ``scale``."""
    config = SynthConfig(scenes=scene + 1, seed=seed, image_scale=scale)
    plan = plan_scene(config, scene)
    light = scene_lighting(plan.rng, plan.night)
    renderer = SceneRenderer(plan.world, plan.cameras, light, plan.rng, scale)
    return [renderer.render(plan.poses[k]) for k in frames]


def write_jpeg(path: Path, rgb: np.ndarray, quality: int) -> Path:
    ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    path.write_bytes(buf.tobytes())
    return path


def predictor_image(image: np.ndarray, input_size: tuple[int, int], resize_filter: str):
    """The Predictor's network image (un-normalised back to 0-255, cropped to the image)."""
    eye = np.eye(4)
    k = np.array([[1000.0, 0, 800], [0, 1000.0, 450], [0, 0, 1]])
    view = CameraView(image, k, eye, FULL)
    batch, _, _ = camera_set_inputs({"c": view}, ["c"], input_size, resize_filter=resize_filter)
    w, h = network_image_size(FULL, input_size)
    chw = batch[0, :, :h, :w] * np.float32(PIXEL_STD)[:, None, None]
    chw += np.float32(PIXEL_MEAN)[:, None, None]
    return chw.transpose(1, 2, 0)


def compare(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Mean absolute difference (grey levels) and PSNR (dB) of two images."""
    d = a.astype(np.float64) - b.astype(np.float64)
    mse = float(np.mean(d**2))
    return float(np.mean(np.abs(d))), (10 * np.log10(255.0**2 / mse) if mse > 0 else np.inf)


def stats(image: np.ndarray) -> tuple[float, float]:
    """Mean grey level and mean absolute Laplacian (detail: edges, texture and noise)."""
    grey = cv2.cvtColor(np.clip(np.rint(image), 0, 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
    lap = cv2.Laplacian(grey.astype(np.float32), cv2.CV_32F)
    return float(grey.mean()), float(np.abs(lap).mean())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=9101)
    parser.add_argument("--scene", type=int, default=0)
    parser.add_argument("--frames", type=int, nargs="+", default=[0, 20])
    parser.add_argument("--quality", type=int, default=88, help="maptr-synth's JPEG quality")
    parser.add_argument("--input-size", type=int, nargs=2, default=[128, 192], help="H W")
    parser.add_argument("--resize-filter", default="area")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    input_size = tuple(args.input_size)
    size = network_image_size(FULL, input_size)
    renders = {s: render(args.seed, args.scene, args.frames, s) for s in (1.0, 0.5, 0.2)}
    rows: dict[str, dict[str, list[tuple[float, ...]]]] = {}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        for f, _frame in enumerate(args.frames):
            for cam in renders[1.0][f]:
                imgs = {s: renders[s][f][cam] for s in renders}
                files = {s: write_jpeg(tmp / f"{s}_{f}_{cam}.jpg", im, args.quality)
                         for s, im in imgs.items()}  # fmt: skip
                ref = read_scaled(files[0.2], size, resize_filter=args.resize_filter)
                paths = {}
                for s, path in files.items():
                    src = (imgs[s].shape[1], imgs[s].shape[0])
                    tag = f"render@{s}"
                    paths[f"{tag} dataset"] = read_scaled(
                        path, size, src, False, args.resize_filter
                    )
                    paths[f"{tag} predictor"] = predictor_image(
                        read_rgb(path), input_size, args.resize_filter
                    )
                    r = jpeg_reduction(src, size)
                    paths[f"{tag} node (jpeg 1/{r})"] = predictor_image(
                        read_rgb(path, r), input_size, args.resize_filter
                    )
                    paths[f"{tag} pre-jpeg"] = resize_image(imgs[s], size, args.resize_filter)
                for s in (0.5, 0.2):
                    src = (round(1600 * s), round(900 * s))
                    small = resize_image(imgs[1.0], src, "area")
                    path = write_jpeg(tmp / f"cam{s}_{f}_{cam}.jpg", small, args.quality)
                    paths[f"camera {src[0]}x{src[1]} from render@1.0, dataset"] = read_scaled(
                        path, size, src, False, args.resize_filter
                    )
                ref_pre = resize_image(imgs[0.2], size, args.resize_filter)
                full = paths["render@1.0 dataset"]
                for name, img in paths.items():
                    target = ref_pre if name.endswith("pre-jpeg") else ref
                    row = rows.setdefault(name, {}).setdefault(cam, [])
                    row.append((*compare(img, target), *compare(img, full), *stats(img)))
    table = {}
    print(f"network image {size[0]}x{size[1]} ({args.resize_filter}); columns: mean |diff| "
          "(grey levels) / PSNR (dB) against render@0.2 dataset (what training saw; pre-jpeg "
          "rows: its pre-jpeg), the same against render@1.0 dataset, mean level, mean "
          "|Laplacian|; per camera: the first mean |diff|")  # fmt: skip
    for name, per_cam in rows.items():
        all_vals = np.array([v for vals in per_cam.values() for v in vals])
        all_vals[~np.isfinite(all_vals)] = 99.0  # identical images: PSNR shown as 99
        cams = {c: float(np.mean([v[0] for v in vals])) for c, vals in per_cam.items()}
        m = all_vals.mean(axis=0)
        keys = (
            "mean_abs",
            "psnr",
            "mean_abs_vs_full_dataset",
            "psnr_vs_full_dataset",
            "mean_level",
            "laplacian",
        )
        table[name] = {**{k: round(float(v), 3) for k, v in zip(keys, m, strict=True)},
                       "per_camera_mean_abs": cams}  # fmt: skip
        per = ", ".join(f"{c.removeprefix('CAM_')} {v:.2f}" for c, v in cams.items())
        print(
            f"{name:46s} {m[0]:5.2f} / {m[1]:4.1f} | {m[2]:5.2f} / {m[3]:5.1f} | "
            f"{m[4]:5.1f} {m[5]:5.2f}  ({per})"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(table, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
