"""Tests of the MapTR losses: permutation equivalence, gradients, empty ground truth."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from maptr_ros.frames import normalize_bev
from maptr_ros.geometry import (
    NUM_POINTS,
    max_permutations,
    padded_permutation_group,
    permutation_group,
    resample_polyline,
)
from maptr_ros.model.losses import DEFAULT_LOSS_WEIGHTS, build_criterion, sigmoid_focal_loss
from maptr_ros.model.targets import Targets


def _elements(rng: np.random.Generator, m: int):
    """Random resampled elements in metres: (label, pts (20, 2), closed)."""
    out = []
    for i in range(m):
        closed = i % 2 == 1
        raw = rng.uniform([-14, -29], [14, 29], size=(5, 2))
        if closed:
            raw = np.concatenate([raw, raw[:1]])
        pts = resample_polyline(raw)
        if closed:
            pts[-1] = pts[0]
        out.append((1 if closed else 2 * int(rng.integers(0, 2)), pts, closed))
    return out


def _targets(elements, group="full"):
    if not elements:
        g = max_permutations(NUM_POINTS, group)
        empty = torch.zeros(0, g, NUM_POINTS, 2)
        return torch.zeros(0, dtype=torch.int64), empty, torch.zeros(0, g, dtype=torch.bool)
    labels = torch.tensor([e[0] for e in elements], dtype=torch.int64)
    groups, masks = [], []
    for _, pts, closed in elements:
        orders, mask = padded_permutation_group(pts, closed, group)
        orders[mask] = normalize_bev(orders[mask])
        groups.append(orders)
        masks.append(mask)
    return (
        labels,
        torch.tensor(np.stack(groups), dtype=torch.float32),
        torch.tensor(np.stack(masks)),
    )


def _outputs(seed: int, b: int = 2, n: int = 12, layers: int = 2):
    g = torch.Generator().manual_seed(seed)
    cls_logits = torch.randn(layers, b, n, 3, generator=g)
    pts = torch.rand(layers, b, n, NUM_POINTS, 2, generator=g)
    return cls_logits, pts


def _total(criterion, outputs, samples, group="full"):
    targets = [_targets(s, group) for s in samples]
    losses = criterion(*outputs, [Targets(*t) for t in targets])
    return criterion.weighted_total(losses), losses


@pytest.mark.parametrize("group", ["full", "v2"])
def test_loss_is_permutation_equivalent(group):
    rng = np.random.default_rng(0)
    criterion = build_criterion(3)
    outputs = _outputs(0)
    samples = [_elements(rng, 4), _elements(rng, 3)]
    reference, _ = _total(criterion, outputs, samples, group)
    for trial in range(5):
        shuffled = []
        for sample in samples:
            new = []
            for label, pts, closed in sample:
                orders = permutation_group(pts, closed, group)
                other = orders[rng.integers(0, len(orders))]  # any equivalent order
                new.append((label, other, closed))
            order = rng.permutation(len(new))
            shuffled.append([new[i] for i in order])
        total, _ = _total(criterion, outputs, shuffled, group)
        assert abs(total.item() - reference.item()) <= 1e-6 * max(1.0, abs(reference.item())), (
            trial
        )


def test_loss_keys_weights_and_gradients():
    rng = np.random.default_rng(1)
    criterion = build_criterion(3)
    cls_logits, pts = _outputs(1, layers=3)
    cls_logits.requires_grad_(True)
    pts.requires_grad_(True)
    total, losses = _total(criterion, (cls_logits, pts), [_elements(rng, 3), _elements(rng, 2)])
    base = {"loss_cls", "loss_pts", "loss_dir"}
    assert set(losses) == base | {f"{k}_d{i}" for k in base for i in (0, 1)}
    expected = sum(DEFAULT_LOSS_WEIGHTS[re.sub(r"_d\d+$", "", k)] * v for k, v in losses.items())
    torch.testing.assert_close(total, expected)
    total.backward()
    assert torch.isfinite(cls_logits.grad).all() and torch.isfinite(pts.grad).all()
    assert pts.grad.abs().sum() > 0


def test_loss_without_ground_truth_is_finite_and_only_classification():
    criterion = build_criterion(3)
    cls_logits, pts = _outputs(2)
    cls_logits.requires_grad_(True)
    pts.requires_grad_(True)
    empty = ([], [])  # two samples without GT
    total, losses = _total(criterion, (cls_logits, pts), empty)
    assert torch.isfinite(total)
    assert losses["loss_pts"].item() == 0.0 and losses["loss_dir"].item() == 0.0
    expected = sigmoid_focal_loss(cls_logits[-1], torch.zeros_like(cls_logits[-1])).sum()
    torch.testing.assert_close(losses["loss_cls"], expected)  # positives clamped at 1
    total.backward()
    assert torch.isfinite(cls_logits.grad).all()


def test_edge_weight_zero_drops_direction_loss_and_perfect_match_is_zero():
    rng = np.random.default_rng(3)
    criterion = build_criterion(3, dir_weight=0.0)
    sample = _elements(rng, 2)
    labels, gt_pts, gt_mask = _targets(sample)
    cls_logits = torch.full((1, 1, 4, 3), -20.0)
    pts = torch.rand(1, 1, 4, NUM_POINTS, 2)
    pts[0, 0, :2] = gt_pts[:, 0]
    losses = criterion(cls_logits, pts, [Targets(labels, gt_pts, gt_mask)])
    assert "loss_dir" not in losses
    assert losses["loss_pts"].item() < 1e-6
    full = build_criterion(3).layer_losses(
        cls_logits[0], pts[0], [Targets(labels, gt_pts, gt_mask)], num_pos=2.0
    )
    assert full["loss_dir"].item() < 1e-5
