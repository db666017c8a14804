"""How a model does on scenes it was never trained or chosen on: per set and pooled mAP with
scene-bootstrap intervals, the per-scene spread and the worst sets of a few scenes.

Works on decided detections (``evaluator.match_detections``) and the scene of each sample,
so every figure is a re-scoring, never a new matching: the mAP of a scene, of any subset of
scenes (``scene_subset_map``) and of a bootstrap draw come from the same decisions.
``scripts/generalisation.py`` runs a checkpoint over fresh synthetic seeds at two image
sizes and writes these figures for the model card.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from maptr_ros.classes import CLASS_NAMES
from maptr_ros.evaluation.bootstrap import replicate_class_ap, scene_bootstrap
from maptr_ros.evaluation.evaluator import ClassDetections

#: Most subsets scored exactly by ``worst_subset``; beyond, that many random ones.
MAX_SUBSETS = 3000


def scene_subset_map(
    detections: Sequence[ClassDetections], sample_scene: Sequence[str], scenes: Sequence[str]
) -> float:
    """mAP (percent) of the samples of ``scenes`` alone."""
    keep = np.isin(np.asarray(sample_scene), list(scenes)).astype(np.int64)
    return float(replicate_class_ap(detections, keep).mean())


def scene_maps(
    detections: Sequence[ClassDetections], sample_scene: Sequence[str]
) -> dict[str, float]:
    """mAP (percent) of every scene alone, in the order the scenes first appear."""
    names = list(dict.fromkeys(sample_scene))
    return {n: scene_subset_map(detections, sample_scene, [n]) for n in names}


def sample_map(detections: Sequence[ClassDetections], index: int, num_samples: int) -> float:
    """mAP (percent) of one sample over the classes it has ground truth of (nan: none)."""
    counts = np.zeros(num_samples, dtype=np.int64)
    counts[index] = 1
    ap = replicate_class_ap(detections, counts)
    present = [k for k, d in enumerate(detections) if np.any(d.gt_sample == index)]
    return float(ap[present].mean()) if present else float("nan")


def worst_subset(
    detections: Sequence[ClassDetections],
    sample_scene: Sequence[str],
    size: int,
    seed: int = 0,
) -> tuple[float, tuple[str, ...]] | None:
    """The lowest mAP of ``size`` scenes taken together, and those scenes: over every such
    subset (at most ``MAX_SUBSETS``; else as many random ones). None: fewer scenes."""
    names = list(dict.fromkeys(sample_scene))
    if len(names) < size:
        return None
    subsets = list(itertools.islice(itertools.combinations(names, size), MAX_SUBSETS + 1))
    if len(subsets) > MAX_SUBSETS:
        rng = np.random.default_rng(seed)
        subsets = [tuple(rng.choice(names, size, replace=False)) for _ in range(MAX_SUBSETS)]
    scored = [(scene_subset_map(detections, sample_scene, s), tuple(s)) for s in subsets]
    return min(scored)


@dataclass(frozen=True)
class SetFigures:
    """One set of scenes at one image size.

    Attributes:
        map: mAP, percent. class_ap: AP per class, percent.
        interval: 90 % scene-bootstrap interval of ``map``.
        scenes: mAP of every scene alone.
        worst_subset: the lowest mAP of ``subset_size`` scenes together, and those scenes.
        num_samples: samples evaluated.
    """

    map: float
    class_ap: dict[str, float]
    interval: tuple[float, float]
    scenes: dict[str, float]
    worst_subset: tuple[float, tuple[str, ...]] | None
    num_samples: int

    def to_dict(self) -> dict:
        """JSON-ready figures (rounded to 0.01)."""
        worst = None
        if self.worst_subset is not None:
            worst = {"mAP": round(self.worst_subset[0], 2), "scenes": list(self.worst_subset[1])}
        return {
            "mAP": round(self.map, 2),
            "AP": {k: round(v, 2) for k, v in self.class_ap.items()},
            "interval_90": [round(v, 2) for v in self.interval],
            "scene_mAP": {k: round(v, 2) for k, v in self.scenes.items()},
            "worst_subset": worst,
            "num_samples": self.num_samples,
        }


def set_figures(
    detections: Sequence[ClassDetections],
    sample_scene: Sequence[str],
    subset_size: int = 6,
    replicates: int = 1000,
    seed: int = 0,
) -> SetFigures:
    """``SetFigures`` of one run (``match_detections``) with the scene of each sample."""
    n = len(sample_scene)
    class_ap = replicate_class_ap(detections, np.ones(n, dtype=np.int64))
    boot = scene_bootstrap({"run": detections}, sample_scene, replicates, seed)
    return SetFigures(
        map=float(class_ap.mean()),
        class_ap=dict(zip(CLASS_NAMES, (float(v) for v in class_ap), strict=True)),
        interval=boot.interval(boot.map[:, 0]),
        scenes=scene_maps(detections, sample_scene),
        worst_subset=worst_subset(detections, sample_scene, subset_size, seed),
        num_samples=n,
    )


def paired_difference(
    first: Sequence[ClassDetections],
    second: Sequence[ClassDetections],
    sample_scene: Sequence[str],
    replicates: int = 1000,
    seed: int = 0,
) -> tuple[float, tuple[float, float]]:
    """``second`` minus ``first`` in mAP on the same samples, with its 90 % paired
    scene-bootstrap interval."""
    boot = scene_bootstrap({"first": first, "second": second}, sample_scene, replicates, seed)
    n = len(sample_scene)
    ones = np.ones(n, dtype=np.int64)
    diff = float(replicate_class_ap(second, ones).mean() - replicate_class_ap(first, ones).mean())
    return diff, boot.interval(boot.differences()["second"][:, -1])
