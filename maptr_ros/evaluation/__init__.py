"""Chamfer-AP evaluation of vectorized maps (the reference protocol) and its JSON files.

Protocol (MapTR's reference evaluator, reproduced number for number):

- Per class and sample, every prediction and GT element is resampled to 100 points evenly
  spaced by arc length (``maptr_ros.geometry.resample_polylines_xy``, bit for bit
  ``resample_polyline``). As in the reference, a prediction that already has exactly 100
  points is used as it is, and a prediction with fewer than 2 points is dropped (not counted
  as a detection). A GT element with a single point counts as GT but can never be matched
  (the reference fails on it).
- Chamfer distance of a pair: the mean over the prediction's points of the distance to the
  nearest GT point, plus the same the other way round, halved (point sets, as ``cdist``).
- The 2 m buffer pre-filter is implemented, not skipped: a pair is scored only if the
  flat-capped, mitre-joined 2 m buffers of the two resampled lines intersect; otherwise it is
  unmatched. A Chamfer distance under 1.5 m does NOT imply that these buffers meet (two 1 m
  collinear segments end to end with a 0.2 m gap: Chamfer distance 0.7 m, disjoint
  flat-capped buffers), and a zero-length line has an empty buffer, so the filter can change
  results. An exact geometric sufficient condition settles almost every pair; the rest are
  buffered with shapely 2 (``maptr_ros.evaluation.chamfer.buffers_intersect``).
- Matching per sample and class, at thresholds 0.5 / 1.0 / 1.5 m: predictions by descending
  score (numpy's default sort of ``-score`` per sample, so tied scores fall as in the
  reference); each takes its nearest GT (smallest distance, first GT on ties) if within the
  threshold (``<=``) and not yet taken, else it is a false positive (no fall-back).
- AP over all samples: all detections of a class sorted by score (again numpy's default
  sort), cumulative TP/FP in float32 like the reference (perfect predictions give
  0.99999994, not 1), VOC area AP. AP of a class = mean over thresholds; mAP = mean over
  classes, where a class without GT counts as AP 0 (as the reference's final figure).
  All APs in ``EvalResult`` are percentages.
- Pairing: the reference pairs results with ground truth by list position; here they are
  paired by ``sample_token``. Samples are taken in the ground truth's order; a GT sample
  without results has no predictions; results for a token absent from the GT are an error.

Speed: pairs are pruned by exact lower bounds of the Chamfer distance (the boxes of the raw
vertices, so that only elements in some remaining pair are resampled; the boxes of the
resampled lines, then of runs of 10 points); the rest get a float32 distance with a rigorous
error bound, recomputed exactly (float64, bit for bit the reference's) wherever the bound
touches a threshold or a competing GT, so every decision is the exact one. The classes run
in threads.
Reading the JSON files, ``maptr_ros.formats.pts_reader`` converts the ``"pts"`` arrays in
vectorised passes (exactly as ``json`` would) and ``json`` reads only the rest.
``reference_loop`` holds a plain loop implementation of the same protocol that the tests
compare against.
"""

from __future__ import annotations

from maptr_ros.evaluation.evaluator import THRESHOLDS, EvalError, EvalResult, evaluate
from maptr_ros.formats.reference_json import (
    EvalFormatError,
    load_gt_json,
    load_results_json,
    save_gt_json,
    save_results_json,
)

__all__ = [
    "THRESHOLDS",
    "EvalError",
    "EvalFormatError",
    "EvalResult",
    "evaluate",
    "load_gt_json",
    "load_results_json",
    "save_gt_json",
    "save_results_json",
]
