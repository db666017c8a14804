"""Tests of post-processing: top-k decoding, metres, closed rings."""

from __future__ import annotations

import numpy as np
import torch

from maptr_ros.classes import MapClass
from maptr_ros.frames import normalize_bev
from maptr_ros.model.postprocess import postprocess


def test_topk_over_query_and_class_in_metres():
    torch.manual_seed(0)
    b, n = 2, 10
    cls_logits = torch.full((2, b, n, 3), -8.0)
    pts = torch.rand(2, b, n, 20, 2)
    # Final layer: query 3 scores highest as boundary, query 7 next as divider.
    cls_logits[-1, 0, 3, MapClass.BOUNDARY] = 4.0
    cls_logits[-1, 0, 7, MapClass.DIVIDER] = 2.0
    cls_logits[0, 0, 5, 0] = 9.0  # an earlier layer must be ignored
    line = np.stack([np.linspace(-10, 10, 20), np.linspace(-20, 25, 20)], axis=1)
    pts[-1, 0, 3] = torch.from_numpy(normalize_bev(line)).float()
    out = postprocess(cls_logits, pts, top_k=5)
    assert len(out) == b and all(len(s) == 5 for s in out)
    first, second = out[0][:2]
    assert first.class_id == MapClass.BOUNDARY and second.class_id == MapClass.DIVIDER
    assert abs(first.score - 1 / (1 + np.exp(-4.0))) < 1e-6
    np.testing.assert_allclose(first.pts_bev, line, atol=1e-4)
    assert not first.closed
    scores = [e.score for e in out[1]]
    assert scores == sorted(scores, reverse=True)
    assert len(postprocess(cls_logits, pts, top_k=500)[0]) == n * 3


def test_closed_elements_and_threshold():
    cls_logits = torch.full((1, 3, 3), -8.0)
    cls_logits[0, 0, MapClass.PED_CROSSING] = 3.0
    cls_logits[0, 1, MapClass.BOUNDARY] = 2.0
    cls_logits[0, 2, MapClass.BOUNDARY] = 1.0
    t = np.linspace(0, 2 * np.pi, 20)
    ring = np.stack([3 * np.cos(t), 5 * np.sin(t)], axis=1)
    ring[-1] += [0.3, 0.2]  # a predicted ring does not close exactly
    open_line = np.stack([np.linspace(-15, 15, 20), np.zeros(20)], axis=1)
    pts = torch.from_numpy(normalize_bev(np.stack([ring, ring, open_line]))).float()[None]
    elems = postprocess(cls_logits, pts, top_k=9, score_threshold=0.5)
    assert [e.class_id for e in elems[0]] == [1, 2, 2]
    ped, ring_boundary, open_boundary = elems[0]
    assert ped.closed and ring_boundary.closed and not open_boundary.closed
    np.testing.assert_array_equal(ped.pts_bev[0], ped.pts_bev[-1])
    assert open_boundary.pts_bev[0, 0] < -14.9 and open_boundary.pts_bev[-1, 0] > 14.9
