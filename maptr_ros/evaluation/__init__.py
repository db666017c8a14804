"""Chamfer-AP evaluation of vectorized maps (the reference protocol) and its JSON files."""

from __future__ import annotations

from maptr_ros.evaluation.io import (
    EvalFormatError,
    load_gt_json,
    load_results_json,
    save_gt_json,
    save_results_json,
)

__all__ = [
    "EvalFormatError",
    "load_gt_json",
    "load_results_json",
    "save_gt_json",
    "save_results_json",
]
