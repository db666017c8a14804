"""Tests of the Chamfer-AP evaluator: known answers, invariances, fast versus loop."""

from __future__ import annotations

import numpy as np
import pytest

from maptr_ros.bench.evaluator import random_dataset
from maptr_ros.classes import MapClass
from maptr_ros.elements import MapElement
from maptr_ros.evaluation import EvalError, evaluate
from maptr_ros.evaluation.chamfer import (
    Lines,
    all_pairs,
    buffers_intersect,
    chamfer_distance,
    chamfer_pairs,
    decisive_chamfer,
    shapely_buffers_intersect,
)
from maptr_ros.evaluation.matching import nearest_gt
from maptr_ros.evaluation.reference_loop import evaluate_loop
from maptr_ros.geometry import resample_polyline, resample_polylines_batch

DIV, PED, BND = MapClass.DIVIDER, MapClass.PED_CROSSING, MapClass.BOUNDARY


def _line(x: float, y0: float = -10.0, y1: float = 10.0) -> np.ndarray:
    return np.array([[x, y0], [x, y1]])


def test_batch_resample_equals_single_resample_bit_for_bit():
    rng = np.random.default_rng(3)
    lines = [rng.normal(size=(int(rng.integers(1, 25)), 2)) * 10 for _ in range(300)]
    lines += [np.zeros((4, 2)), np.array([[0.0, 0], [0, 0], [1, 1], [1, 1], [2, 0]])]
    lines += [np.array([[1.0, 2.0]]), np.array([[0.0, 0.0], [3.0, 4.0]])]
    batch = resample_polylines_batch(lines, 100)
    single = np.stack([resample_polyline(p, 100) for p in lines])
    assert np.array_equal(batch, single)


def test_chamfer_pairs_equal_the_plain_formula():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(7, 100, 2)), rng.normal(size=(5, 100, 2))
    pi, gi = np.repeat(np.arange(7), 5), np.tile(np.arange(5), 7)
    got = chamfer_pairs(Lines.from_points(a), Lines.from_points(b), pi, gi)
    want = [chamfer_distance(a[i], b[j]) for i, j in zip(pi, gi, strict=True)]
    assert np.array_equal(got, want)
    lateral = resample_polylines_batch([_line(0.0), _line(0.75)], 100)
    assert chamfer_distance(lateral[0], lateral[1]) == pytest.approx(0.75, abs=1e-12)


def test_perfect_predictions_give_100_and_none_give_0():
    _, gts = random_dataset(15, seed=1)
    preds = {
        t: [MapElement(e.class_id, e.pts_bev, 1.0 - 0.01 * i, e.closed) for i, e in enumerate(g)]
        for t, g in gts.items()
    }
    perfect = evaluate(preds, gts)
    assert np.all(perfect.num_gt > 0)
    # float32 TP/FP as in the reference: 0.99999994 rather than 1 is allowed.
    assert perfect.map_pct == pytest.approx(100.0, abs=1e-4)
    assert np.all(perfect.ap_pct > 99.9999)
    empty = evaluate({}, gts)
    assert empty.map_pct == 0.0
    assert np.all(empty.num_pred == 0)


def _hand_built() -> tuple[dict, dict]:
    gt = [MapElement(DIV, _line(x)) for x in (-9.0, -3.0, 3.0, 9.0)]
    far = _line(0.0, 25.0, 29.0)  # nowhere near any GT
    preds = [
        MapElement(DIV, _line(-9.0), 0.9),  # TP (gt 0)
        MapElement(DIV, far, 0.8),  # FP
        MapElement(DIV, _line(-3.0), 0.7),  # TP (gt 1)
        MapElement(DIV, _line(-9.0), 0.6),  # FP: gt 0 is taken, no fall-back
        MapElement(DIV, _line(3.75), 0.5),  # 0.75 m from gt 2: FP at 0.5 m, TP above
        MapElement(DIV, far + 0.5, 0.4),  # FP
    ]
    return {"s": preds}, {"s": gt}


def test_hand_built_precision_recall_curve_gives_its_exact_ap():
    preds, gts = _hand_built()
    result = evaluate(preds, gts)
    # 1.0 / 1.5 m: TP FP TP FP TP FP over 4 GT -> recall .25 .25 .5 .5 .75 .75,
    # precision 1 .5 2/3 .5 .6 .5; VOC area = .25 * (1 + 2/3 + .6).
    ap_loose = 0.25 * (1 + 2 / 3 + 0.6)
    # 0.5 m: TP FP TP FP FP FP -> area = .25 * (1 + 2/3).
    ap_tight = 0.25 * (1 + 2 / 3)
    np.testing.assert_allclose(
        result.ap_pct[DIV], [100 * ap_tight, 100 * ap_loose, 100 * ap_loose], atol=1e-4
    )
    recall, precision = result.curves[(int(DIV), 1.0)]
    np.testing.assert_allclose(recall, [0.25, 0.25, 0.5, 0.5, 0.75, 0.75], atol=1e-7)
    np.testing.assert_allclose(precision, [1, 0.5, 2 / 3, 0.5, 0.6, 0.5], atol=1e-7)
    # Classes without GT count as 0 in the mean.
    assert result.map_pct == pytest.approx(result.class_ap_pct[DIV] / 3, abs=1e-9)
    assert result.ap_pct[PED].tolist() == [0.0, 0.0, 0.0]


def test_buffer_prefilter_and_zero_length_predictions():
    # End to end, 1.2 m apart: Chamfer 0.7 m, but the flat-capped buffers do not meet.
    gt = {"s": [MapElement(DIV, np.array([[1.2, 0.0], [2.2, 0.0]]))]}
    pred = {"s": [MapElement(DIV, np.array([[0.0, 0.0], [1.0, 0.0]]), 0.9)]}
    lines = resample_polylines_batch([pred["s"][0].pts_bev, gt["s"][0].pts_bev], 100)
    assert chamfer_distance(lines[0], lines[1]) < 1.0
    assert not shapely_buffers_intersect(lines[:1], lines[1:])[0]
    assert evaluate(pred, gt).ap_pct[DIV].tolist() == [0.0, 0.0, 0.0]
    # A zero-length prediction sitting on the GT never matches (its buffer is empty).
    point = {"s": [MapElement(DIV, np.array([[1.5, 0.0], [1.5, 0.0]]), 0.9)]}
    assert evaluate(point, gt).ap_pct[DIV].tolist() == [0.0, 0.0, 0.0]
    # Moved onto the GT's side, it does match.
    beside = {"s": [MapElement(DIV, np.array([[1.3, 0.5], [2.1, 0.5]]), 0.9)]}
    assert evaluate(beside, gt).ap_pct[DIV, 1] > 99.99


def test_fast_buffer_test_agrees_with_shapely():
    preds, gts = random_dataset(8, seed=5)
    p_pts = [e.pts_bev for v in preds.values() for e in v]
    g_pts = [e.pts_bev for v in gts.values() for e in v]
    p_sample = np.repeat(np.arange(len(preds)), [len(v) for v in preds.values()])
    g_sample = np.repeat(np.arange(len(gts)), [len(v) for v in gts.values()])
    p, g = resample_polylines_batch(p_pts, 100), resample_polylines_batch(g_pts, 100)
    lp, lg = Lines.from_points(p), Lines.from_points(g)
    pi, gi = all_pairs(p_sample, g_sample)
    near = chamfer_pairs(lp, lg, pi, gi) <= 3.0  # the fast test is meant for near pairs
    pi, gi = pi[near], gi[near]
    assert len(pi) > 50
    fast = buffers_intersect(lp, lg, pi, gi)
    assert np.array_equal(fast, shapely_buffers_intersect(p[pi], g[gi]))


def _reverse(data: dict) -> dict:
    return {
        t: [MapElement(e.class_id, e.pts_bev[::-1], e.score, e.closed) for e in v]
        for t, v in data.items()
    }


def _rotate_rings(data: dict, shift: int) -> dict:
    out = {}
    for t, v in data.items():
        out[t] = []
        for e in v:
            pts = e.pts_bev
            if e.closed:
                ring = np.roll(pts[:-1], shift, axis=0)
                pts = np.concatenate([ring, ring[:1]])
            out[t].append(MapElement(e.class_id, pts, e.score, e.closed))
    return out


def test_reversing_points_changes_nothing():
    preds, gts = random_dataset(25, seed=2)
    base = evaluate(preds, gts)
    for p, g in ((_reverse(preds), gts), (preds, _reverse(gts)), (_reverse(preds), _reverse(gts))):
        np.testing.assert_allclose(evaluate(p, g).ap_pct, base.ap_pct, atol=1e-9)


def test_rotating_a_polygon_start_vertex_moves_ap_by_at_most_001():
    # Enough samples (~370 crossings) that one prediction crossing a threshold, as its
    # resampled points move by a centimetre or two, cannot move an AP by 0.01 alone.
    preds, gts = random_dataset(200, seed=0)
    base = evaluate(preds, gts)
    for shift in (1, 2):
        rotated = evaluate(_rotate_rings(preds, shift), _rotate_rings(gts, shift))
        # AP as a fraction may move by 0.01 (1 point of percent).
        assert np.abs(rotated.ap_pct - base.ap_pct).max() <= 1.0
        assert abs(rotated.map_pct - base.map_pct) <= 1.0


def _edge_cases(preds: dict, gts: dict) -> None:
    """Add the reference's corner cases to a random data set, in place."""
    tokens = list(gts)
    g0 = gts[tokens[0]]
    # Tied scores competing for the same GT (numpy's sort decides), 20 of them.
    base = g0[0]
    preds[tokens[0]] += [
        MapElement(base.class_id, resample_polyline(base.pts_bev, 20) + 0.1 * k, 0.55)
        for k in range(20)
    ]
    # Zero-length, single-point and 100-point predictions.
    preds[tokens[1]] += [
        MapElement(DIV, np.repeat(g0[0].pts_bev[:1], 20, axis=0), 0.95),
        MapElement(BND, np.array([[0.0, 0.0]]), 0.99),
        MapElement(PED, resample_polyline(gts[tokens[1]][0].pts_bev, 100), 0.77),
    ]
    # A sample without GT but with predictions, and one without predictions.
    gts["no-gt"] = []
    preds["no-gt"] = [MapElement(DIV, _line(0.0), 0.5)]
    gts["no-pred"] = [MapElement(BND, _line(5.0))]


def test_fast_evaluator_equals_the_loop_reference_on_random_data():
    preds, gts = random_dataset(30, num_preds=30, seed=7)
    _edge_cases(preds, gts)
    fast = evaluate(preds, gts)
    loop = evaluate_loop(preds, gts)
    assert np.all(fast.num_gt > 0) and np.all(fast.num_pred > 0)
    assert 5.0 < fast.map_pct < 99.0  # a non-trivial case
    np.testing.assert_allclose(fast.ap_pct / 100.0, loop, atol=1e-6, rtol=0)


def test_thresholds_and_token_pairing():
    preds, gts = _hand_built()
    one = evaluate(preds, gts, thresholds=(1.0,))
    assert one.ap_pct.shape == (3, 1)
    assert one.ap_pct[DIV, 0] == pytest.approx(100 * 0.25 * (1 + 2 / 3 + 0.6), abs=1e-4)
    with pytest.raises(EvalError, match="without ground truth"):
        evaluate({"other": []}, gts)
    table = evaluate(preds, gts).format_table()
    assert "mAP" in table and "divider" in table


def test_float32_chamfer_decides_thresholds_and_ties_as_the_exact_one():
    rng = np.random.default_rng(11)
    base = resample_polylines_batch([np.array([[0.0, -5], [0.3, 5], [0, 12]])] * 6, 100)
    # Offsets exactly at the thresholds, and a duplicated GT (an exact tie).
    gts = base + np.array([0.5, 1.0, 1.5, 0.0, 0.0, 3.0])[:, None, None] * [1.0, 0.0]
    preds = np.concatenate([base[:1], base[:1] + rng.normal(0, 0.4, (30, 100, 2))])
    lp, lg = Lines.from_points(preds), Lines.from_points(gts)
    pi, gi = np.repeat(np.arange(len(preds)), len(gts)), np.tile(np.arange(len(gts)), len(preds))
    exact = chamfer_pairs(lp, lg, pi, gi)
    np.testing.assert_allclose(exact[:3], [0.5, 1.0, 1.5], atol=1e-12)
    got = decisive_chamfer(lp, lg, pi, gi, (0.5, 1.0, 1.5))
    np.testing.assert_allclose(got, exact, atol=1e-4)
    for thr in (0.5, 1.0, 1.5):
        assert np.array_equal(got <= thr, exact <= thr)
    assert np.array_equal(
        nearest_gt(len(preds), pi, gi, got), nearest_gt(len(preds), pi, gi, exact)
    )
