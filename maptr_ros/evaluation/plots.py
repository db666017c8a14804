"""Pictures of an evaluation: precision-recall curves, BEV and camera views, scene videos.

The BEV and camera drawings come from ``maptr_ros.visualization``; this module lays them
out per sample and writes the files.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from maptr_ros.classes import CLASS_COLORS
from maptr_ros.elements import MapElement
from maptr_ros.evaluation.evaluator import EvalResult


def save_pr_curves(path: str | Path, result: EvalResult) -> Path:
    """One precision-recall panel per class, a curve per threshold, AP in the legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = len(result.class_names)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 4.0), squeeze=False)
    for c, name in enumerate(result.class_names):
        ax = axes[0, c]
        for k, thr in enumerate(result.thresholds):
            recall, precision = result.curves[(c, thr)]
            shade = 0.45 + 0.55 * (k + 1) / len(result.thresholds)
            color = tuple(min(1.0, v * shade + (1 - shade) * 0.2) for v in CLASS_COLORS[c])
            ax.plot(
                np.concatenate([[0.0], recall]),
                np.concatenate([[precision[0] if len(precision) else 0.0], precision]),
                color=color,
                linestyle=("-", "--", ":")[k % 3],
                label=f"{thr:g} m: AP {result.ap_pct[c, k]:.1f}",
            )
        ax.set(
            title=f"{name} (AP {result.class_ap_pct[c]:.1f}, {int(result.num_gt[c])} GT)",
            xlabel="recall",
            ylabel="precision",
            xlim=(0, 1),
            ylim=(0, 1.02),
        )
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", fontsize=8)
    fig.suptitle(f"Chamfer AP, mAP {result.map_pct:.2f} over {result.num_samples} samples")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _above(elements: Sequence[MapElement], score_threshold: float) -> list[MapElement]:
    return [e for e in elements if e.score >= score_threshold]


def save_sample_pictures(
    out_dir: str | Path,
    token: str,
    preds: Sequence[MapElement],
    gts: Sequence[MapElement],
    record: Any = None,
    score_threshold: float = 0.3,
) -> list[Path]:
    """BEV of predictions over GT, and (given the sample's record) the camera mosaic.

    Args:
        out_dir: folder for ``<token>_bev.png`` and ``<token>_cameras.jpg``.
        token: the sample token (file names).
        preds: predictions, metres BEV.
        gts: ground truth, metres BEV.
        record: a ``maptr_ros.data.nuscenes.SampleRecord`` (image paths, intrinsics,
            ``T_camera_from_bev``); None draws the BEV only.
        score_threshold: predictions below this score are not drawn.

    Returns:
        The files written.
    """
    from maptr_ros import visualization as vis

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    shown = _above(preds, score_threshold)
    bev = vis.render_bev(gts=gts, preds=shown, title=token[:12])
    written = [out_dir / f"{token}_bev.png"]
    _write_rgb(written[0], bev)
    if record is not None:
        mosaic = camera_mosaic(record, shown)
        written.append(out_dir / f"{token}_cameras.jpg")
        _write_rgb(written[-1], mosaic)
    return written


def camera_mosaic(record: Any, preds: Sequence[MapElement]) -> np.ndarray:
    """The sample's camera images with the predictions projected, as one RGB mosaic."""
    from maptr_ros import visualization as vis
    from maptr_ros.data.image_cache import read_rgb

    images = []
    for i, path in enumerate(record.image_paths):
        img = read_rgb(path)
        images.append(
            vis.draw_on_camera(img, preds, record.intrinsics[i], record.T_camera_from_bev[i])
        )
    return vis.camera_mosaic(images, record.camera_names)


def save_scene_video(
    path: str | Path,
    records: Sequence[Any],
    preds: dict[str, list[MapElement]],
    gts: dict[str, list[MapElement]],
    fps: float = 2.0,
    score_threshold: float = 0.3,
) -> Path:
    """An MP4 of one scene: per key frame, the BEV of predictions over GT."""
    import imageio.v2 as imageio

    from maptr_ros import visualization as vis

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=16) as writer:
        for rec in records:
            token = rec.sample_token
            frame = vis.render_bev(
                gts=gts.get(token, []),
                preds=_above(preds.get(token, []), score_threshold),
                title=f"{rec.scene_name} {token[:8]}",
            )
            writer.append_data(_even(frame))
    return path


def _even(img: np.ndarray) -> np.ndarray:
    """Pad an RGB image to multiples of 16 pixels (what the H.264 encoder wants)."""
    h, w = img.shape[:2]
    ph, pw = (-h) % 16, (-w) % 16
    return np.pad(img, ((0, ph), (0, pw), (0, 0)), constant_values=255) if ph or pw else img


def _write_rgb(path: Path, rgb: np.ndarray) -> None:
    import cv2

    cv2.imwrite(str(path), cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
