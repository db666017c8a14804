"""``maptr-export``: a trained MapTR (or a random network of a config) as one ONNX graph,
checked against PyTorch in ONNX Runtime.

    maptr-export --checkpoint models/maptr_default.pt --onnx maptr.onnx
    maptr-export --config nano --onnx nano.onnx

Inputs ``images (B, 6, 3, H, W)`` float32 (normalised, padded), ``lidar2img (B, 6, 4, 4)``
float32 (BEV frame to padded-image pixels), ``camera_mask (B, 6)`` bool; outputs
``cls_logits (L, B, N, 3)`` and ``pts (L, B, N, 20, 2)`` (normalised BEV ``(x, y)``), per
decoder layer, exactly as ``MapTR.forward``.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from maptr_ros.errors import MaptrError, report_error
from maptr_ros.model import build_model
from maptr_ros.model.config import CONFIGS
from maptr_ros.model.example_inputs import example_inputs
from maptr_ros.model.maptr import MapTR
from maptr_ros.model.onnx_export import export_onnx
from maptr_ros.runtime.predictor import Predictor

#: Largest point difference (normalised BEV units) the check accepts.
POINTS_TOLERANCE = 1e-3


def load_model(checkpoint: Path) -> MapTR:
    """The network of a maptr_ros checkpoint (through the ``Predictor``'s checks)."""
    return Predictor(checkpoint, device="cpu", backend="reference").model


def check_onnx(model: MapTR, path: Path, seed: int = 0) -> dict[str, float]:
    """Run the ONNX file in ONNX Runtime and PyTorch on the same random inputs (two cameras
    masked); the largest absolute differences of logits and points."""
    import onnxruntime as ort

    torch.manual_seed(seed)
    images, lidar2img = example_inputs(model.config, 1)
    mask = torch.ones(1, model.config.num_cameras, dtype=torch.bool)
    mask[0, 1::3] = False
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feeds = {"images": images.numpy(), "lidar2img": lidar2img.numpy(), "camera_mask": mask.numpy()}
    got_cls, got_pts = session.run(None, feeds)
    with torch.no_grad():
        want_cls, want_pts = model.eval()(images, lidar2img, mask)
    return {
        "cls_logits": float(np.abs(got_cls - want_cls.numpy()).max()),
        "pts": float(np.abs(got_pts - want_pts.numpy()).max()),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``maptr-export``."""
    parser = argparse.ArgumentParser(prog="maptr-export", description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", type=Path, help="a maptr_ros checkpoint (.pt)")
    source.add_argument("--config", choices=list(CONFIGS), help="random weights of a config")
    parser.add_argument("--onnx", type=Path, required=True, help="output .onnx file")
    parser.add_argument("--batch", type=int, default=1, help="fixed batch size (1)")
    parser.add_argument("--opset", type=int, default=17, help="ONNX opset, >= 16 (17)")
    parser.add_argument("--no-check", action="store_true", help="skip the ONNX Runtime check")
    args = parser.parse_args(argv)
    try:
        model = load_model(args.checkpoint) if args.checkpoint else build_model(args.config)
        print(f"exporting {model.config.name} to {args.onnx} ...", flush=True)
        path = export_onnx(model, args.onnx, args.batch, args.opset)
    except MaptrError as exc:
        return report_error("maptr-export", exc, status=1)
    size_mb = path.stat().st_size / 1e6
    print(f"wrote {path} ({size_mb:.1f} MB)")
    if args.no_check or args.batch != 1:
        return 0
    diffs = check_onnx(model, path)
    ok = diffs["pts"] <= POINTS_TOLERANCE
    print(
        f"ONNX Runtime vs PyTorch: max |d logits| {diffs['cls_logits']:.1e}, "
        f"max |d pts| {diffs['pts']:.1e} (tolerance {POINTS_TOLERANCE:g}): "
        f"{'ok' if ok else 'MISMATCH'}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
