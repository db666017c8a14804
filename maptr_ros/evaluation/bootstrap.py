"""How much of a difference in AP is the choice of validation samples: a paired bootstrap.

Samples of one scene are strongly correlated (the same roads seen from nearby poses), so the
unit of resampling is the scene: each replicate draws as many scenes as there are, with
replacement, and scores every run on the same draw. A scene drawn twice counts twice (its
predictions and its ground truth are duplicated, exactly as if the samples were listed twice).
Matching is per sample, so each run is matched once (``match_detections``) and every replicate
only re-scores: a thousand replicates take seconds.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from maptr_ros.classes import CLASS_NAMES, NUM_CLASSES
from maptr_ros.evaluation.evaluator import ClassDetections, score_detections


def replicate_class_ap(
    detections: Sequence[ClassDetections], sample_counts: np.ndarray
) -> np.ndarray:
    """AP in percent ``(num_classes,)`` (mean over thresholds) with sample ``i`` counted
    ``sample_counts[i]`` times (0: left out).

    Args:
        detections: one run's ``match_detections`` output.
        sample_counts: ``(S,)`` non-negative integer multiplicity of each sample.
    """
    repeated = []
    for det in detections:
        pred_idx = np.repeat(np.arange(len(det.pred_sample)), sample_counts[det.pred_sample])
        gt_idx = np.repeat(np.arange(len(det.gt_sample)), sample_counts[det.gt_sample])
        repeated.append(
            ClassDetections(
                det.pred_sample[pred_idx], det.pred_scores[pred_idx], det.tp[:, pred_idx],
                det.gt_sample[gt_idx],
            )
        )  # fmt: skip
    # score_detections uses the threshold values only to label its curves.
    thresholds = [float(k) for k in range(detections[0].tp.shape[0] if detections else 0)]
    return score_detections(repeated, thresholds, int(sample_counts.sum())).class_ap_pct


@dataclass(frozen=True)
class BootstrapResult:
    """Per-replicate scores of several runs on the same scene draws.

    Attributes:
        names: the runs, in the order given (the first is the reference of ``differences``).
        class_ap: ``(R, num_runs, num_classes)`` AP per class, percent.
        map: ``(R, num_runs)`` mAP, percent.
        num_scenes: scenes resampled.
    """

    names: tuple[str, ...]
    class_ap: np.ndarray
    map: np.ndarray
    num_scenes: int

    def interval(self, values: np.ndarray, level: float = 0.9) -> tuple[float, float]:
        """Percentile interval of ``values (R,)`` at ``level``."""
        lo, hi = np.percentile(values, [50 * (1 - level), 50 * (1 + level)])
        return float(lo), float(hi)

    def differences(self) -> dict[str, np.ndarray]:
        """``{name: (R, num_classes + 1)}`` run minus the first run, per class then mAP."""
        both = np.concatenate([self.class_ap, self.map[:, :, None]], axis=2)
        return {n: both[:, i] - both[:, 0] for i, n in enumerate(self.names) if i > 0}


def scene_bootstrap(
    runs: Mapping[str, Sequence[ClassDetections]],
    sample_scene: Sequence[str],
    replicates: int = 1000,
    seed: int = 0,
) -> BootstrapResult:
    """Score every run on the same ``replicates`` draws of scenes (with replacement).

    Args:
        runs: ``{name: match_detections(...)}``, all against the same ground truth (same
            samples, same order).
        sample_scene: ``(S,)`` the scene of each sample, in the ground truth's order.
        replicates: number of draws.
        seed: the draws' random seed.

    Raises:
        ValueError: no runs, or a run's samples do not fit ``sample_scene``.
    """
    if not runs:
        msg = "scene_bootstrap needs at least one run"
        raise ValueError(msg)
    scene_names, sample_to_scene = np.unique(np.asarray(sample_scene), return_inverse=True)
    num_samples = len(sample_to_scene)
    for name, det in runs.items():
        top = max((int(d.gt_sample.max(initial=-1)) for d in det), default=-1)
        top = max(top, max((int(d.pred_sample.max(initial=-1)) for d in det), default=-1))
        if top >= num_samples:
            msg = (
                f"run {name!r} has sample index {top}, but only {num_samples} samples have scenes"
            )
            raise ValueError(msg)
    rng = np.random.default_rng(seed)
    num_scenes = len(scene_names)
    class_ap = np.zeros((replicates, len(runs), NUM_CLASSES))
    for r in range(replicates):
        scene_counts = np.bincount(rng.integers(num_scenes, size=num_scenes), minlength=num_scenes)
        sample_counts = scene_counts[sample_to_scene]
        for i, det in enumerate(runs.values()):
            class_ap[r, i] = replicate_class_ap(det, sample_counts)
    return BootstrapResult(
        names=tuple(runs),
        class_ap=class_ap,
        map=class_ap.mean(axis=2),
        num_scenes=num_scenes,
    )


def format_comparison(result: BootstrapResult, point: Mapping[str, np.ndarray]) -> str:
    """Markdown table: each run's AP per class and mAP on the full set (``point[name]``:
    ``(num_classes + 1,)``), and for each later run its difference from the first with the
    90 % interval over the draws and how often the draws agree on its sign."""
    cols = [*CLASS_NAMES, "mAP"]
    head = ["run", *cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    first = result.names[0]
    diffs = result.differences()
    for name in result.names:
        cells = [name]
        for k in range(len(cols)):
            value = float(point[name][k])
            if name == first:
                cells.append(f"{value:.1f}")
                continue
            delta = value - float(point[first][k])
            lo, hi = result.interval(diffs[name][:, k])
            same_sign = float(np.mean(np.sign(diffs[name][:, k]) == np.sign(delta))) * 100
            cells.append(
                f"{value:.1f} ({delta:+.1f}, 90% [{lo:+.1f}, {hi:+.1f}], {same_sign:.0f}%)"
            )
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
