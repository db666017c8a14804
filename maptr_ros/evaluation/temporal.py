"""Temporal figures of predicted maps over drives: frame-to-frame consistency, id switches and
the consistency-aware mAP (C-mAP, after MapTracker). numpy and scipy only, no ROS, no torch.

The definitions, in short (docs/evaluation.md, "Temporal figures", has them in full):

* consistency: for each two consecutive frames ``a``, ``b`` of a drive, ``a``'s elements are
  moved into ``b``'s BEV frame by the ego motion. Each element is taken as its 100 points
  evenly spaced by arc length, clipped to the overlap of the two BEV windows (the points
  inside both); an element with fewer than ``min_points`` points there takes no part. The
  share of ``a``'s elements in the overlap that have a same-class element of ``b`` (clipped
  the same way) within ``consistency_m`` Chamfer distance. Ground truth gives the same
  figure, the ceiling of what the predictions can reach.
* id switches: predictions are matched to the ground truth per frame as in the AP
  (``switch_threshold_m``); a GT element matched to another track id than the one it was
  matched to the last time it was matched is one switch. Reported per 100 frames.
* C-mAP: the AP again, over the same predictions, but a true positive whose track id is not
  the first id that ever matched its GT element (in the drive, class and threshold) counts
  as a false positive, as does a true positive with no id (0, a tentative track).

GT elements have no identity of their own: ground truth is tracked with the same
``ElementTracker`` (ego poses, its own ``TrackerParams``) to give it one. Prediction ids are
the recorded ones when there are any, else the tracker's over the frames in time order (what
the node's own tracker gives).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from maptr_ros.classes import CLASS_NAMES, NUM_CLASSES
from maptr_ros.data.sample_record import SampleRecord
from maptr_ros.elements import SCORE_THRESHOLD, MapElement
from maptr_ros.evaluation.chamfer import box_distance, chamfer_distance
from maptr_ros.evaluation.evaluator import (
    EVAL_POINTS,
    THRESHOLDS,
    ClassDetections,
    EvalResult,
    match_detections,
    score_detections,
)
from maptr_ros.frames import PC_RANGE, apply_transform, invert_transform
from maptr_ros.geometry import resample_polylines_xy
from maptr_ros.tracking import ElementTracker, TrackerParams

ElementsByToken = Mapping[str, Sequence[MapElement]]
IdsByToken = Mapping[str, np.ndarray]


@dataclass(frozen=True)
class Frame:
    """One frame of a drive, for the temporal figures.

    Attributes:
        token: the key of its elements in the predictions and ground truth.
        drive: the drive (scene) it belongs to; a drive's frames come one after the other,
            in time order.
        T_global_from_bev: ``(4, 4)`` its BEV frame in a fixed frame (nuScenes ``global``,
            a bag's ``map``).
    """

    token: str
    drive: str
    T_global_from_bev: np.ndarray


@dataclass(frozen=True)
class TemporalParams:
    """How the temporal figures are taken (defaults: the documented ones).

    Attributes:
        consistency_m: Chamfer distance within which an element counts as seen again.
        min_points: of an element's ``num_points`` points, how many must lie in the overlap
            of two windows for it to take part in the consistency.
        switch_threshold_m: the Chamfer threshold of the matching for the id switches.
        thresholds: the AP thresholds of the C-mAP (and of the mAP it is compared with).
        score_threshold: predictions scoring below this are left out of every figure (the
            node publishes and tracks only those above it).
        tracker: the tracker that gives the predictions ids when none are recorded.
        gt_tracker: the tracker that gives the ground truth its ids.
        pc_range: the BEV window, metres.
        num_points: points each element is resampled to.
    """

    consistency_m: float = 1.0
    min_points: int = 5
    switch_threshold_m: float = 1.0
    thresholds: tuple[float, ...] = THRESHOLDS
    score_threshold: float = SCORE_THRESHOLD
    tracker: TrackerParams = field(default_factory=TrackerParams)
    gt_tracker: TrackerParams = field(default_factory=TrackerParams)
    pc_range: tuple[float, ...] = PC_RANGE
    num_points: int = EVAL_POINTS


@dataclass(frozen=True)
class Consistency:
    """Frame-to-frame consistency of one side (predictions or ground truth).

    Attributes:
        seen: ``(num_classes,)`` elements in an overlap seen again in the next frame.
        counted: ``(num_classes,)`` elements in an overlap.
    """

    seen: np.ndarray
    counted: np.ndarray

    @property
    def pct(self) -> float:
        """The share seen again over all classes, percent (nan when none counted)."""
        total = int(self.counted.sum())
        return 100.0 * int(self.seen.sum()) / total if total else float("nan")

    @property
    def class_pct(self) -> np.ndarray:
        """``(num_classes,)`` the share per class, percent (nan where none counted)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return 100.0 * self.seen / np.where(self.counted > 0, self.counted, np.nan)


@dataclass(frozen=True)
class TemporalResult:
    """The temporal figures of a set of drives.

    Attributes:
        num_frames: frames evaluated.
        num_drives: drives (scenes) they form.
        consistency: of the predictions.
        gt_consistency: of the ground truth (the ceiling).
        id_switches: id switches over all frames.
        map_result: the AP of the predictions the figures use (above ``score_threshold``).
        cmap_result: their consistency-aware AP.
        ids_source: ``"recorded"`` (the outputs' own ids) or ``"tracker"``.
        params: how they were taken.
    """

    num_frames: int
    num_drives: int
    consistency: Consistency
    gt_consistency: Consistency
    id_switches: int
    map_result: EvalResult
    cmap_result: EvalResult
    ids_source: str
    params: TemporalParams

    @property
    def id_switches_per_100(self) -> float:
        """Id switches per 100 frames."""
        return 100.0 * self.id_switches / self.num_frames if self.num_frames else 0.0

    def format(self) -> str:
        """A few lines for people."""
        p = self.params
        c, g = self.consistency, self.gt_consistency
        per_class = ", ".join(
            f"{name} {_pct(v)}" for name, v in zip(CLASS_NAMES, c.class_pct, strict=True)
        )
        return "\n".join(
            [
                f"temporal figures ({self.num_frames} frames, {self.num_drives} drive(s), "
                f"predictions scoring >= {p.score_threshold:g}, ids: {self.ids_source})",
                f"  consistency: {_pct(c.pct)} of {int(c.counted.sum())} elements seen again "
                f"within {p.consistency_m:g} m ({per_class}); ground truth {_pct(g.pct)}",
                f"  id switches: {self.id_switches} ({self.id_switches_per_100:.2f} per 100 "
                f"frames, matching at {p.switch_threshold_m:g} m)",
                f"  C-mAP {self.cmap_result.map_pct:.2f} (mAP of the same predictions "
                f"{self.map_result.map_pct:.2f})",
            ]
        )

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (percentages; nan where nothing was counted becomes null)."""

        def num(v: float) -> float | None:
            return None if np.isnan(v) else float(v)

        def side(c: Consistency) -> dict[str, Any]:
            return {
                "percent": num(c.pct),
                "counted": int(c.counted.sum()),
                "classes": {
                    name: {"percent": num(v), "counted": int(n)}
                    for name, v, n in zip(CLASS_NAMES, c.class_pct, c.counted, strict=True)
                },
            }

        p = self.params
        return {
            "num_frames": self.num_frames,
            "num_drives": self.num_drives,
            "score_threshold": p.score_threshold,
            "ids_source": self.ids_source,
            "consistency_m": p.consistency_m,
            "consistency": side(self.consistency),
            "gt_consistency": side(self.gt_consistency),
            "switch_threshold_m": p.switch_threshold_m,
            "id_switches": self.id_switches,
            "id_switches_per_100_frames": self.id_switches_per_100,
            "C-mAP": self.cmap_result.map_pct,
            "C-AP": {
                name: float(v)
                for name, v in zip(CLASS_NAMES, self.cmap_result.class_ap_pct, strict=True)
            },
            "mAP_same_predictions": self.map_result.map_pct,
        }


def _pct(value: float) -> str:
    """A percentage for people, ``n/a`` for nan (nothing counted)."""
    return "n/a" if np.isnan(value) else f"{value:.1f} %"


def consecutive_pairs(frames: Sequence[Frame]) -> list[tuple[Frame, Frame]]:
    """The pairs of consecutive frames of the same drive."""
    return [(a, b) for a, b in itertools.pairwise(frames) if a.drive == b.drive]


def in_window(pts: np.ndarray, pc_range: Sequence[float]) -> np.ndarray:
    """``(...)`` whether BEV points ``(..., 2)`` lie in the window (edges included)."""
    x, y = pts[..., 0], pts[..., 1]
    return (x >= pc_range[0]) & (x <= pc_range[3]) & (y >= pc_range[1]) & (y <= pc_range[4])


def _clipped(
    elements: Sequence[MapElement], T_other_from_own: np.ndarray, params: TemporalParams
) -> tuple[np.ndarray, np.ndarray]:
    """Elements' resampled points ``(N, n, 2)`` (own BEV frame) and which lie in the overlap
    of their window and the other frame's ``(N, n)``."""
    n = params.num_points
    if not elements:
        return np.zeros((0, n, 2)), np.zeros((0, n), dtype=bool)
    x, y = resample_polylines_xy([e.pts_bev for e in elements], n)
    pts = np.stack([x, y], axis=-1)
    in_other = apply_transform(T_other_from_own, pts)[..., :2]
    return pts, in_window(pts, params.pc_range) & in_window(in_other, params.pc_range)


def pair_consistency(
    elements_a: Sequence[MapElement],
    elements_b: Sequence[MapElement],
    T_b_from_a: np.ndarray,
    params: TemporalParams,
) -> tuple[np.ndarray, np.ndarray]:
    """Of frame ``a``'s elements in the overlap, per class: how many are seen again in the
    next frame ``b`` and how many there are (``(num_classes,)`` each).

    Args:
        elements_a, elements_b: the two frames' elements, BEV frames.
        T_b_from_a: ``(4, 4)`` ``a``'s BEV frame in ``b``'s.
    """
    seen = np.zeros(NUM_CLASSES, dtype=np.int64)
    counted = np.zeros(NUM_CLASSES, dtype=np.int64)
    pts_a, in_a = _clipped(elements_a, T_b_from_a, params)
    pts_b, in_b = _clipped(elements_b, invert_transform(T_b_from_a), params)
    pts_a = apply_transform(T_b_from_a, pts_a)[..., :2] if len(pts_a) else pts_a
    class_b = np.array([e.class_id for e in elements_b], dtype=np.int64)
    usable_b = in_b.any(axis=1) & np.array([len(e.pts_bev) >= 2 for e in elements_b], bool)
    parts_b = [pts_b[j][in_b[j]] for j in range(len(elements_b))]
    boxes_b = [_box(p) for p in parts_b]
    lo_b = np.array([b[0] for b in boxes_b]).reshape(-1, 2)
    hi_b = np.array([b[1] for b in boxes_b]).reshape(-1, 2)
    for i, e in enumerate(elements_a):
        if len(e.pts_bev) < 2 or in_a[i].sum() < params.min_points:
            continue
        counted[e.class_id] += 1
        part = pts_a[i][in_a[i]]
        lo, hi = _box(part)
        candidates = np.flatnonzero((class_b == e.class_id) & usable_b)
        # the gap between two point sets' boxes is a lower bound of their Chamfer distance:
        # the nearest boxes first, none beyond the threshold
        gaps = box_distance(lo, hi, lo_b[candidates], hi_b[candidates])
        order = np.argsort(gaps, kind="stable")
        for j in candidates[order[gaps[order] <= params.consistency_m]].tolist():
            if chamfer_distance(part, parts_b[j]) <= params.consistency_m:
                seen[e.class_id] += 1
                break
    return seen, counted


def _box(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The bounding box ``(lo, hi)``, each ``(2,)``, of points ``(K, 2)`` (empty: inverted)."""
    if not len(pts):
        return np.full(2, np.inf), np.full(2, -np.inf)
    return pts.min(axis=0), pts.max(axis=0)


def consistency(
    frames: Sequence[Frame], elements: ElementsByToken, params: TemporalParams
) -> Consistency:
    """Frame-to-frame consistency of ``elements`` over the drives of ``frames``."""
    seen = np.zeros(NUM_CLASSES, dtype=np.int64)
    counted = np.zeros(NUM_CLASSES, dtype=np.int64)
    for a, b in consecutive_pairs(frames):
        T_b_from_a = invert_transform(b.T_global_from_bev) @ a.T_global_from_bev
        s, c = pair_consistency(elements[a.token], elements[b.token], T_b_from_a, params)
        seen += s
        counted += c
    return Consistency(seen, counted)


def track_drives(
    frames: Sequence[Frame], elements: ElementsByToken, params: TrackerParams
) -> dict[str, np.ndarray]:
    """Ids ``(N,)`` uint32 for each frame's elements: the tracker run over each drive in
    time order, in a fixed frame (the drive's first BEV frame). Ids are unique over all
    drives."""
    tracker = ElementTracker(params)
    ids: dict[str, np.ndarray] = {}
    T_track_from_global = np.eye(4)
    for i, frame in enumerate(frames):
        if i == 0 or frames[i - 1].drive != frame.drive:
            tracker.reset()
            T_track_from_global = invert_transform(frame.T_global_from_bev)
        els = elements[frame.token]
        result = tracker.update(
            [e.class_id for e in els],
            [e.pts_bev for e in els],
            [e.closed for e in els],
            T_track_from_ego=T_track_from_global @ frame.T_global_from_bev,
        )
        ids[frame.token] = result.ids
    return ids


def _tp_identities(
    det: ClassDetections,
    k: int,
    tokens: Sequence[str],
    pred_ids: IdsByToken,
    gt_ids: IdsByToken,
) -> list[tuple[int, int, int]]:
    """The true positives of one class at threshold ``k``, in frame order: ``(index into
    det's predictions, its track id, its GT element's id)`` each."""
    if det.matched_gt is None or det.pred_index is None or det.gt_index is None:
        raise ValueError("detections without their matches (use match_detections' own)")
    tp = np.flatnonzero(det.matched_gt[k] >= 0)
    tp = tp[np.argsort(det.pred_sample[tp], kind="stable")]
    out = []
    for i in tp.tolist():
        g = int(det.matched_gt[k, i])
        track = pred_ids[tokens[det.pred_sample[i]]][det.pred_index[i]]
        identity = gt_ids[tokens[det.gt_sample[g]]][det.gt_index[g]]
        out.append((i, int(track), int(identity)))
    return out


def count_id_switches(
    detections: Sequence[ClassDetections],
    k: int,
    tokens: Sequence[str],
    pred_ids: IdsByToken,
    gt_ids: IdsByToken,
) -> int:
    """Id switches at threshold ``k`` of ``detections``: a GT element's true positive whose
    track id differs from that of its previous true positive. Ids 0 (tentative tracks on
    either side) are passed over."""
    switches = 0
    for det in detections:
        last: dict[int, int] = {}
        for _, track, identity in _tp_identities(det, k, tokens, pred_ids, gt_ids):
            if track == 0 or identity == 0:
                continue
            switches += last.get(identity, track) != track
            last[identity] = track
    return switches


def consistent_detections(
    detections: Sequence[ClassDetections],
    num_thresholds: int,
    tokens: Sequence[str],
    pred_ids: IdsByToken,
    gt_ids: IdsByToken,
) -> list[ClassDetections]:
    """``detections`` at their first ``num_thresholds`` thresholds, where a true positive
    stays one only if its track id is the first that matched its GT element (a true positive
    of id 0 never does; one whose GT element has no id always does)."""
    out = []
    for det in detections:
        tp = det.tp[:num_thresholds].copy()
        for k in range(num_thresholds):
            owner: dict[int, int] = {}
            for i, track, identity in _tp_identities(det, k, tokens, pred_ids, gt_ids):
                if identity == 0:
                    continue
                if track == 0 or owner.setdefault(identity, track) != track:
                    tp[k, i] = 0.0
        out.append(ClassDetections(det.pred_sample, det.pred_scores, tp, det.gt_sample))
    return out


def temporal_figures(
    frames: Sequence[Frame],
    preds: ElementsByToken,
    gts: ElementsByToken,
    params: TemporalParams | None = None,
    pred_ids: IdsByToken | None = None,
) -> TemporalResult:
    """Every temporal figure of predictions over drives.

    Args:
        frames: the frames, each drive's one after the other in time order.
        preds: ``{token: [MapElement]}`` predictions, BEV frames (a token without any: none).
        gts: ``{token: [MapElement]}`` ground truth, every frame's.
        params: how the figures are taken (default: ``TemporalParams()``).
        pred_ids: ``{token: (N,)}`` recorded track ids of ``preds`` (in their order); None
            or all zero: the tracker gives them.
    """
    params = params or TemporalParams()
    tokens = [f.token for f in frames]
    kept: dict[str, list[MapElement]] = {}
    kept_ids: dict[str, np.ndarray] = {}
    for t in tokens:
        elements = list(preds.get(t, ()))
        keep = np.array([e.score >= params.score_threshold for e in elements], dtype=bool)
        kept[t] = [e for e, k in zip(elements, keep, strict=True) if k]
        if pred_ids is not None and t in pred_ids:
            kept_ids[t] = np.asarray(pred_ids[t]).reshape(len(elements))[keep]
    recorded = bool(kept_ids) and any(ids.any() for ids in kept_ids.values())
    if not recorded:
        kept_ids = track_drives(frames, kept, params.tracker)
    gts_in_order = {t: list(gts[t]) for t in tokens}
    gt_ids = track_drives(frames, gts_in_order, params.gt_tracker)

    thresholds = tuple(float(t) for t in params.thresholds)
    all_thresholds = (*thresholds, float(params.switch_threshold_m))
    detections = match_detections(kept, gts_in_order, all_thresholds, params.num_points)
    switches = count_id_switches(detections, len(thresholds), tokens, kept_ids, gt_ids)
    plain = [
        ClassDetections(d.pred_sample, d.pred_scores, d.tp[: len(thresholds)], d.gt_sample)
        for d in detections
    ]
    consistent = consistent_detections(detections, len(thresholds), tokens, kept_ids, gt_ids)
    return TemporalResult(
        num_frames=len(frames),
        num_drives=len({f.drive for f in frames}),
        consistency=consistency(frames, kept, params),
        gt_consistency=consistency(frames, gts_in_order, params),
        id_switches=switches,
        map_result=score_detections(plain, thresholds, len(frames)),
        cmap_result=score_detections(consistent, thresholds, len(frames)),
        ids_source="recorded" if recorded else "tracker",
        params=params,
    )


def frames_from_records(records: Sequence[SampleRecord]) -> list[Frame]:
    """The frames of dataset samples: drives are scenes, each in time order."""
    ordered = sorted(records, key=lambda r: (r.scene_name, r.timestamp))
    return [Frame(r.sample_token, r.scene_name, r.T_global_from_bev) for r in ordered]
