#!/usr/bin/env python3
"""``docs/images/camera_augment.jpg``: one synthetic camera image as the network sees it
(rendered at 1600 x 900 and at 320 x 180), and each camera-appearance augmentation of
``maptr_ros.data.augment`` at a strength of its range, on the 1600 x 900 one.

    python scripts/camera_augment_figure.py [--out docs/images/camera_augment.jpg]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import cv2
import numpy as np

from maptr_ros.camera.preprocess import resize_image
from maptr_ros.data.augment import AugmentConfig, camera_appearance, camera_source_image
from maptr_ros.data.image_cache import read_rgb
from maptr_ros.data.synth.camera_renderer import SceneRenderer
from maptr_ros.data.synth.config import SynthConfig
from maptr_ros.data.synth.lighting import scene_lighting
from maptr_ros.data.synth.writer import plan_scene

ROOT = Path(__file__).resolve().parents[1]
SIZE = (192, 108)  # the shipped model's camera image
OFF = AugmentConfig(photometric=False, gridmask=False)


def render_front(scale: float) -> np.ndarray:
    """The front camera at key frame 0 of seed 9101's first scene, rendered at ``scale``."""
    plan = plan_scene(SynthConfig(scenes=1, seed=9101, image_scale=scale), 0)
    light = scene_lighting(plan.rng, plan.night)
    return SceneRenderer(plan.world, plan.cameras, light, plan.rng, scale).render(plan.poses[0])[
        "CAM_FRONT"
    ]


def tiles(image_path: Path, small_path: Path) -> list[tuple[str, np.ndarray]]:
    """(label, network image) of the plain image, the 320x180 render and each augmentation."""
    plain = resize_image(read_rgb(image_path), SIZE)
    out = [("rendered at 1600x900", plain)]
    out.append(
        ("rendered at 320x180 (the training data)", resize_image(read_rgb(small_path), SIZE))
    )
    for width in (320,):
        cfg = dataclasses.replace(
            OFF, source_width_range=(width, width), jpeg_quality_range=(88, 88)
        )
        img = camera_source_image(lambda r: read_rgb(image_path, r), (1600, 900), SIZE,
                                  np.random.default_rng(0), cfg)  # fmt: skip
        out.append((f"1600x900 as a {width} px camera, JPEG 88", img))
    steps = {
        "JPEG quality 35": dataclasses.replace(OFF, jpeg_prob=1, jpeg_quality_range=(35, 35)),
        "blur sigma 1.0": dataclasses.replace(OFF, blur_prob=1, blur_sigma_range=(1.0, 1.0)),
        "exposure -0.7 EV": dataclasses.replace(OFF, exposure_prob=1, exposure_range=(-0.7, -0.7)),
        "exposure +0.7 EV": dataclasses.replace(OFF, exposure_prob=1, exposure_range=(0.7, 0.7)),
        "white balance": dataclasses.replace(OFF, white_balance_prob=1, white_balance_range=0.15),
        "noise sigma 4": dataclasses.replace(OFF, noise_prob=1, noise_sigma_range=(4.0, 4.0)),
    }
    for label, cfg in steps.items():
        out.append((label, camera_appearance(plain, np.random.default_rng(2), cfg)))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--out", type=Path, default=ROOT / "docs" / "images" / "camera_augment.jpg"
    )
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        paths = [Path(tmp) / "full.jpg", Path(tmp) / "small.jpg"]
        for path, scale in zip(paths, (1.0, 0.2), strict=True):
            cv2.imwrite(str(path), render_front(scale)[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 88])
        shown = []
        for label, img in tiles(*paths):
            big = cv2.resize(img, (SIZE[0] * 2, SIZE[1] * 2), interpolation=cv2.INTER_NEAREST)
            band = np.full((22, big.shape[1], 3), 255, np.uint8)
            cv2.putText(band, label, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1,
                        cv2.LINE_AA)  # fmt: skip
            shown.append(np.concatenate([band, big]))
    rows = [np.concatenate(shown[i : i + 3], axis=1) for i in range(0, len(shown), 3)]
    grid = np.concatenate(rows, axis=0)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), grid[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
