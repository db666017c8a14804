"""Export a MapTR network to ONNX (``images``, ``lidar2img``, ``camera_mask`` in; per-layer
``cls_logits`` and ``pts`` out).

The command line is ``maptr-export`` (``maptr_ros.export``). The export uses the
TorchScript-based exporter (opset 17, for ``grid_sample`` and ``ScatterElements`` with add);
the batch size is fixed at export time.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import torch

from maptr_ros.model.example_inputs import example_inputs
from maptr_ros.model.maptr import MapTR

INPUT_NAMES = ("images", "lidar2img", "camera_mask")
OUTPUT_NAMES = ("cls_logits", "pts")


def export_onnx(model: MapTR, path: str | Path, batch: int = 1, opset: int = 17) -> Path:
    """Write ``model`` (in eval mode, fp32) as an ONNX graph for a fixed batch size.

    Inputs: ``images (B, N_cam, 3, H, W)`` float32, ``lidar2img (B, N_cam, 4, 4)`` float32,
    ``camera_mask (B, N_cam)`` bool; outputs as ``MapTR.forward``.
    """
    config = model.config
    model = model.eval().to(memory_format=torch.contiguous_format)
    images, lidar2img = example_inputs(config, batch)
    mask = torch.ones(batch, config.num_cameras, dtype=torch.bool)
    path = Path(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer warnings about constant shapes
        torch.onnx.export(
            model,
            (images, lidar2img, mask),
            str(path),
            dynamo=False,
            opset_version=opset,
            input_names=list(INPUT_NAMES),
            output_names=list(OUTPUT_NAMES),
        )
    return path
