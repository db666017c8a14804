"""Tests of the hierarchical Hungarian matcher against a brute-force search."""

from __future__ import annotations

import itertools

import numpy as np
import torch

from maptr_ros.geometry import padded_permutation_group, resample_polyline
from maptr_ros.model.matcher import HungarianMatcher, focal_class_cost
from maptr_ros.model.targets import Targets

NUM_PTS = 6  # small elements keep the permutation groups small for the brute force


def _random_gt(rng: np.random.Generator, m: int, group: str = "full"):
    labels, groups, masks = [], [], []
    for _ in range(m):
        closed = bool(rng.random() < 0.4)
        raw = rng.random((4, 2))
        if closed:
            raw = np.concatenate([raw, raw[:1]])
        pts = resample_polyline(raw, NUM_PTS)
        if closed:
            pts[-1] = pts[0]
        orders, mask = padded_permutation_group(pts, closed, group)
        labels.append(1 if closed else int(rng.choice([0, 2])))
        groups.append(orders)
        masks.append(mask)
    return (
        torch.tensor(labels, dtype=torch.int64),
        torch.tensor(np.stack(groups), dtype=torch.float32).reshape(m, -1, NUM_PTS, 2),
        torch.tensor(np.stack(masks)),
    )


def _brute_force(cls_logits, pts, labels, gt_pts, gt_mask, matcher):
    """Minimum total cost over all injective GT -> query maps and all permutations."""
    n, m = cls_logits.shape[0], len(labels)
    cls_cost = focal_class_cost(cls_logits, labels)  # (N, M)
    best = (np.inf, None)
    for queries in itertools.permutations(range(n), m):
        total = 0.0
        for j, q in enumerate(queries):
            costs = [
                (pts[q] - gt_pts[j, g]).abs().sum().item()
                for g in range(gt_pts.shape[1])
                if gt_mask[j, g]
            ]
            total += matcher.cls_weight * cls_cost[q, j].item() + matcher.pts_weight * min(costs)
        if total < best[0]:
            best = (total, queries)
    return best


def test_matcher_equals_brute_force():
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    matcher = HungarianMatcher()
    for trial in range(6):
        b, n = 2, 5
        gts = [_random_gt(rng, int(m)) for m in rng.integers(1, 4, size=b)]
        cls_logits = torch.randn(b, n, 3)
        pts = torch.rand(b, n, NUM_PTS, 2)
        matches = matcher(cls_logits, pts, [Targets(*g) for g in gts])
        for s, (labels, gt_pts, gt_mask) in enumerate(gts):
            match = matches[s]
            assert len(match.pred_idx) == len(labels)
            best_cost, best_queries = _brute_force(
                cls_logits[s], pts[s], labels, gt_pts, gt_mask, matcher
            )
            got = 0.0
            cls_cost = focal_class_cost(cls_logits[s], labels)
            for q, j, g in zip(match.pred_idx, match.gt_idx, match.perm_idx, strict=True):
                assert gt_mask[j, g]
                pts_cost = (pts[s, q] - gt_pts[j, g]).abs().sum().item()
                got += matcher.cls_weight * cls_cost[q, j].item() + matcher.pts_weight * pts_cost
            assert abs(got - best_cost) < 1e-4, f"trial {trial} sample {s}"
            assigned = dict(zip(match.gt_idx.tolist(), match.pred_idx.tolist(), strict=True))
            assert tuple(assigned[j] for j in range(len(labels))) == best_queries


def test_matcher_picks_the_matching_permutation():
    rng = np.random.default_rng(1)
    labels, gt_pts, gt_mask = _random_gt(rng, 3)
    n_valid = gt_mask.sum(1)
    perm = torch.tensor([int(rng.integers(0, int(k))) for k in n_valid])
    # Predictions are exactly the GT in a chosen permutation, at queries 4, 0, 2.
    pts = torch.rand(1, 6, NUM_PTS, 2)
    queries = torch.tensor([4, 0, 2])
    pts[0, queries] = gt_pts[torch.arange(3), perm]
    cls_logits = torch.full((1, 6, 3), -5.0)
    cls_logits[0, queries, labels] = 5.0
    (match,) = HungarianMatcher()(cls_logits, pts, [Targets(labels, gt_pts, gt_mask)])
    got = {int(j): (int(q), int(g)) for q, j, g in zip(*match, strict=True)}
    for j in range(3):
        q, g = got[j]
        assert q == int(queries[j])
        torch.testing.assert_close(gt_pts[j, g], gt_pts[j, perm[j]])


def test_matcher_never_picks_padded_permutations_and_handles_empty_gt():
    rng = np.random.default_rng(2)
    labels, gt_pts, gt_mask = _random_gt(rng, 2, group="v2")
    empty = (
        torch.zeros(0, dtype=torch.int64),
        torch.zeros(0, *gt_pts.shape[1:]),
        torch.zeros(0, gt_pts.shape[1], dtype=torch.bool),
    )
    pts = torch.full((2, 4, NUM_PTS, 2), -10000.0)  # right on the fill value
    matches = HungarianMatcher()(
        torch.randn(2, 4, 3), pts, [Targets(labels, gt_pts, gt_mask), Targets(*empty)]
    )
    assert bool(gt_mask[matches[0].gt_idx, matches[0].perm_idx].all())
    assert len(matches[1].pred_idx) == 0
