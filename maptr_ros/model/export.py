"""Export a MapTR network to ONNX (``images``, ``lidar2img``, ``camera_mask`` in; per-layer
``cls_logits`` and ``pts`` out).

Usage: ``python -m maptr_ros.model.export CHECKPOINT OUT.onnx`` or ``--config nano`` for a
randomly initialised network. The export uses the TorchScript-based exporter (opset 17, for
``grid_sample`` and ``ScatterElements`` with add); the batch size is fixed at export time.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import torch

from maptr_ros.model.config import CONFIGS, MapTRConfig
from maptr_ros.model.maptr import MapTR, build_model

INPUT_NAMES = ("images", "lidar2img", "camera_mask")
OUTPUT_NAMES = ("cls_logits", "pts")


def export_onnx(model: MapTR, path: str | Path, batch: int = 1, opset: int = 17) -> Path:
    """Write ``model`` (in eval mode, fp32) as an ONNX graph for a fixed batch size.

    Inputs: ``images (B, N_cam, 3, H, W)`` float32, ``lidar2img (B, N_cam, 4, 4)`` float32,
    ``camera_mask (B, N_cam)`` bool; outputs as ``MapTR.forward``.
    """
    from maptr_ros.model.summary import example_inputs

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


def _load(checkpoint: str) -> MapTR:
    ckpt = torch.load(checkpoint, map_location="cpu", weights_only=True)
    if not isinstance(ckpt, dict) or "model" not in ckpt or "config" not in ckpt:
        msg = f"{checkpoint} is not a maptr_ros checkpoint (no 'model' and 'config' keys)"
        raise ValueError(msg)
    model = build_model(MapTRConfig.from_dict(ckpt["config"]))
    model.load_state_dict(ckpt["model"])
    return model


def main(argv: list[str] | None = None) -> None:
    """Command line: export a checkpoint (or a random network of a config) to ONNX."""
    parser = argparse.ArgumentParser(description="Export a MapTR network to ONNX.")
    parser.add_argument("checkpoint", nargs="?", help="a maptr_ros training checkpoint (.pt)")
    parser.add_argument("out", help="output .onnx file")
    parser.add_argument("--config", choices=list(CONFIGS), help="random weights of a config")
    parser.add_argument("--batch", type=int, default=1, help="fixed batch size of the graph")
    parser.add_argument("--opset", type=int, default=17, help="ONNX opset (>= 16)")
    args = parser.parse_args(argv)
    if (args.checkpoint is None) == (args.config is None):
        parser.error("give either a checkpoint or --config")
    try:
        model = _load(args.checkpoint) if args.checkpoint else build_model(args.config)
        path = export_onnx(model, args.out, args.batch, args.opset)
    except (OSError, ValueError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(1) from None
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
