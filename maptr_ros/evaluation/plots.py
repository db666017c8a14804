"""Pictures of an evaluation: precision-recall curves, BEV and camera views, scene videos.

The BEV and camera drawings come from ``maptr_ros.visualization``; this module lays them
out per sample and writes the files.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from maptr_ros import visualization as vis
from maptr_ros.camera.preprocess import lidar2img_matrix
from maptr_ros.classes import CLASS_COLORS
from maptr_ros.data.image_cache import read_rgb
from maptr_ros.data.sample_record import SampleRecord
from maptr_ros.elements import SCORE_THRESHOLD, MapElement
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


def save_comparison_bars(
    path: str | Path,
    names: Sequence[str],
    point: Sequence[np.ndarray],
    intervals: Sequence[np.ndarray],
    labels: Sequence[str],
) -> Path:
    """Grouped bars: one group per label (classes, then mAP), one bar per run.

    Args:
        names: the runs.
        point: per run ``(L,)`` AP in percent on the full set.
        intervals: per run ``(2, L)`` lower and upper ends of its 90 % bootstrap interval.
        labels: the ``L`` group labels.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    x = np.arange(len(labels))
    width = 0.8 / max(1, len(names))
    fig, ax = plt.subplots(figsize=(2.0 + 1.6 * len(labels), 3.8))
    for i, (name, run_ap, run_span) in enumerate(zip(names, point, intervals, strict=True)):
        value = np.asarray(run_ap, dtype=float)
        span = np.asarray(run_span, dtype=float)
        err = np.stack([value - span[0], span[1] - value]).clip(min=0)
        offset = (i - (len(names) - 1) / 2) * width
        ax.bar(x + offset, value, width, label=name, yerr=err, capsize=3)
    ax.set_xticks(x, labels)
    ax.set_ylabel("AP (%)")
    ax.set_title("Chamfer AP per run (error bars: its own 90 % scene-bootstrap interval)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def save_comparison_pictures(
    out_dir: str | Path,
    token: str,
    runs: Sequence[tuple[str, Sequence[MapElement]]],
    gts: Sequence[MapElement],
    score_threshold: float = SCORE_THRESHOLD,
) -> Path:
    """``<token>_compare.png``: one BEV panel per run (its name on top), predictions over
    the same ground truth. Returns the file written."""
    panels = []
    for name, preds in runs:
        panel = np.ascontiguousarray(bev_picture(preds, gts, score_threshold))
        for color, thickness in (((255, 255, 255), 4), ((0, 0, 0), 1)):
            cv2.putText(
                panel, name, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, color, thickness, cv2.LINE_AA
            )
        panels.append(panel)
    picture = panels[0]
    for panel in panels[1:]:
        picture = vis.side_by_side(picture, panel)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{token}_compare.png"
    vis.save_png(path, picture)
    return path


def bev_picture(
    preds: Sequence[MapElement],
    gts: Sequence[MapElement],
    score_threshold: float = SCORE_THRESHOLD,
) -> np.ndarray:
    """BEV ``(H, W, 3)`` RGB of predictions (class colours, scores) over the ground truth."""
    return vis.draw_bev(
        pred=preds, gt=gts, score_threshold=score_threshold, show_scores=True, px_per_m=10.0
    )


def camera_picture(
    record: SampleRecord, preds: Sequence[MapElement], score_threshold: float = SCORE_THRESHOLD
) -> np.ndarray:
    """The sample's camera images with the predictions projected, as one RGB mosaic.

    Args:
        record: the sample (image paths, intrinsics, ``T_camera_from_bev``,
            ``T_ego_from_bev``).
        preds: predictions, metres BEV.
        score_threshold: predictions below this score are not drawn.
    """
    images = [
        vis.draw_elements_on_image(
            read_rgb(path),
            preds,
            lidar2img_matrix(record.intrinsics[i], record.T_camera_from_bev[i]),
            T_ego_from_bev=record.T_ego_from_bev,
            thickness=3,
            score_threshold=score_threshold,
        )
        for i, path in enumerate(record.image_paths)
    ]
    return vis.camera_mosaic(images, record.camera_names)


def save_sample_pictures(
    out_dir: str | Path,
    token: str,
    preds: Sequence[MapElement],
    gts: Sequence[MapElement],
    record: SampleRecord | None = None,
    score_threshold: float = SCORE_THRESHOLD,
) -> list[Path]:
    """``<token>_bev.png`` (predictions over GT) and, given the record, ``<token>_cameras.jpg``.

    Returns the files written.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [out_dir / f"{token}_bev.png"]
    vis.save_png(written[0], bev_picture(preds, gts, score_threshold))
    if record is not None:
        written.append(out_dir / f"{token}_cameras.jpg")
        _write_jpeg(written[-1], camera_picture(record, preds, score_threshold))
    return written


def save_scene_video(
    path: str | Path,
    records: Sequence[SampleRecord],
    preds: dict[str, list[MapElement]],
    gts: dict[str, list[MapElement]],
    fps: float = 2.0,
    score_threshold: float = SCORE_THRESHOLD,
    cameras: bool = True,
) -> Path:
    """An MP4 of one scene's key frames: camera mosaic (optional) beside the BEV."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=1) as writer:
        for rec in records:
            token = rec.sample_token
            frame = bev_picture(preds.get(token, []), gts.get(token, []), score_threshold)
            if cameras:
                mosaic = camera_picture(rec, preds.get(token, []), score_threshold)
                frame = vis.side_by_side(mosaic, frame)
            writer.append_data(vis.pad_to_even(frame))
    return path


def _write_jpeg(path: Path, rgb: np.ndarray) -> None:
    cv2.imwrite(str(path), cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
