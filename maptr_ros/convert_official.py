"""``maptr-convert``: official MapTR checkpoints to maptr_ros checkpoints, and the check that
the converted network reproduces the reference's outputs.

    maptr-convert maptr_nano_r18_110e.pth --out models/maptr_nano_official.pt
    maptr-convert --check models/maptr_nano_official.pt --inputs INPUTS.npz \\
        --reference OUTPUTS.npz [--dump MINE.npz] [--json REPORT.json]

The converted file is an ordinary maptr_ros checkpoint (``mapper``, ``maptr-eval
--checkpoint``, ``maptr-bag offline`` and ``Predictor`` run it); its ``origin`` entry names
the official checkpoint it came from, and the ``Predictor``'s ``model_id`` says ``official``.

``--check`` inputs follow the reference's test-time layout: ``images (1, N_cam, 3, H, W)``
normalised and padded, ``lidar2img (1, N_cam, 4, 4)`` LiDAR frame to padded-image pixels,
``can_bus (18,)`` after the first-frame zeroing. The reference outputs are
``all_cls_scores (L, 1, V, 3)`` logits, ``all_pts_preds (L, 1, V, 20, 2)`` normalised
points, ``bev_embed (1, H*W, C)`` and ``final_query_index`` / ``final_labels`` /
``final_scores`` of the top 50.
"""

from __future__ import annotations

import argparse
import json
import sys
import zipfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from maptr_ros.checkpoint import checkpoint_sha256, model_payload, save_checkpoint
from maptr_ros.errors import MaptrError, report_error
from maptr_ros.model.from_checkpoint import load_network
from maptr_ros.model.maptr import MapTR
from maptr_ros.model.official import (
    OFFICIAL_CONFIGS,
    OfficialCheckpointError,
    detect_config,
    official_to_maptr,
    read_official,
)
from maptr_ros.model.postprocess import DEFAULT_TOP_K, topk_pairs

#: Default tolerances of ``--check`` (max absolute differences).
LOGITS_TOLERANCE = 1e-3
POINTS_TOLERANCE = 1e-4
BEV_TOLERANCE = 1e-4
#: Scores closer than this to the reference's k-th score may swap places at the top-k edge.
SCORE_TOLERANCE = 1e-4


def convert(official: str | Path, out: str | Path, config: str | None = None) -> dict[str, Any]:
    """Convert an official checkpoint; returns the ``origin`` record written into ``out``.

    Args:
        official: the ``.pth`` file as the reference publishes it.
        out: the maptr_ros checkpoint to write.
        config: an official config name (``maptr_nano_r18_110e``, ``maptr_tiny_r50_24e``) or
            ours (``nano``, ``tiny``) to force; None detects it from the tensors.

    Raises:
        OfficialCheckpointError: unreadable, unsupported, or not fitting the network.
    """
    official = Path(official)
    state, meta = read_official(official)
    name = _official_name(config) if config else detect_config(state)
    model = official_to_maptr(state, OFFICIAL_CONFIGS[name])
    origin = {
        "official": name,
        "file": official.name,
        "sha256": checkpoint_sha256(official),
        "epoch": meta.get("epoch") if isinstance(meta.get("epoch"), int) else None,
    }
    payload = model_payload(model, model.config)
    payload["origin"] = origin
    save_checkpoint(out, payload)
    return origin


def _official_name(config: str) -> str:
    if config in OFFICIAL_CONFIGS:
        return config
    for name, cfg in OFFICIAL_CONFIGS.items():
        if cfg.name == config:
            return name
    choices = ", ".join([*OFFICIAL_CONFIGS, *(c.name for c in OFFICIAL_CONFIGS.values())])
    msg = f"--config {config!r} is not a supported official config; choose one of {choices}"
    raise OfficialCheckpointError(msg)


class ReferenceFileError(MaptrError, ValueError):
    """A reference inputs or outputs file (``.npz``) is missing, unreadable or not this
    network's."""


def read_arrays(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` file; ReferenceFileError if it is missing or not one."""
    try:
        loaded = np.load(path, allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            msg = f"{path} holds one array, not an .npz file of named arrays"
            raise ReferenceFileError(msg)
        with loaded:
            return {k: loaded[k] for k in loaded.files}
    except ReferenceFileError:
        raise
    except FileNotFoundError:
        msg = f"no such file: {path}"
        raise ReferenceFileError(msg) from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        msg = f"cannot read {path}: not a NumPy .npz file ({type(err).__name__})"
        raise ReferenceFileError(msg) from None


@dataclass
class CheckReport:
    """Agreement of a converted network with the reference's outputs (max |difference|)."""

    config: str
    logits_per_layer: list[float]
    points_per_layer: list[float]
    bev: float | None
    topk_agree: int
    topk: int
    topk_boundary_swaps: int
    tolerances: dict[str, float] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        """True when every figure is within its tolerance and the top-k sets agree."""
        tol = self.tolerances
        ok = max(self.logits_per_layer) <= tol["logits"]
        ok &= max(self.points_per_layer) <= tol["points"]
        ok &= self.bev is None or self.bev <= tol["bev"]
        return bool(ok and self.topk_agree + self.topk_boundary_swaps == self.topk)

    def table(self) -> str:
        """A plain-text table of the figures."""
        tol = self.tolerances
        lines = [f"MapTR-{self.config} against the reference outputs (max |difference|)"]
        lines.append("layer  logits      points (normalised)")
        for i, (c, p) in enumerate(zip(self.logits_per_layer, self.points_per_layer, strict=True)):
            lines.append(f"{i:>5}  {c:.3e}   {p:.3e}")
        lines.append(f"tolerance  {tol['logits']:.0e} / {tol['points']:.0e}")
        if self.bev is not None:
            lines.append(f"BEV features: {self.bev:.3e} (tolerance {tol['bev']:.0e})")
        lines.append(
            f"top-{self.topk} (query, label) pairs: {self.topk_agree} agree"
            + (
                f", {self.topk_boundary_swaps} swapped at the edge within "
                f"{tol['score']:.0e} of the {self.topk}-th score"
                if self.topk_boundary_swaps
                else ""
            )
        )
        lines.append("PASS" if self.passed else "FAIL")
        return "\n".join(lines)


def load_converted(path: str | Path) -> MapTR:
    """The network of a maptr_ros checkpoint, fp32, eval mode (CheckpointError if bad)."""
    model, _ = load_network(path)
    return model.eval()


@torch.no_grad()
def run_reference_inputs(model: MapTR, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The network's outputs on reference-layout inputs, in the fixture's conventions."""
    images = torch.from_numpy(np.asarray(inputs["images"], dtype=np.float32))
    lidar2img = torch.from_numpy(np.asarray(inputs["lidar2img"], dtype=np.float32))
    can_bus = None
    if "can_bus" in inputs:
        can_bus = torch.from_numpy(np.asarray(inputs["can_bus"], dtype=np.float32)).reshape(1, -1)
    bev = model.bev_features(images, lidar2img, None, can_bus)
    cls_logits, pts = model.decoder(bev)
    scores, labels, query = topk_pairs(cls_logits[-1], DEFAULT_TOP_K)
    return {
        "all_cls_scores": cls_logits.numpy(),
        "all_pts_preds": pts.numpy(),
        "bev_embed": bev.flatten(2).transpose(1, 2).numpy(),
        "final_scores": scores[0].numpy(),
        "final_labels": labels[0].numpy(),
        "final_query_index": query[0].numpy(),
    }


def compare(
    mine: dict[str, np.ndarray],
    reference: dict[str, np.ndarray],
    config: str,
    tolerances: dict[str, float],
) -> CheckReport:
    """Per-layer differences and the top-k agreement (a pair of ours missing from the
    reference's set counts as a boundary swap when its score is within
    ``tolerances['score']`` of the reference's k-th score)."""
    ref_cls, ref_pts = reference["all_cls_scores"], reference["all_pts_preds"]
    if ref_cls.shape != mine["all_cls_scores"].shape:
        msg = (
            f"reference logits are {ref_cls.shape}, the network gives "
            f"{mine['all_cls_scores'].shape}: not this network's outputs"
        )
        raise ReferenceFileError(msg)
    logits = [
        float(np.abs(a - b).max()) for a, b in zip(mine["all_cls_scores"], ref_cls, strict=True)
    ]
    points = [
        float(np.abs(a - b).max()) for a, b in zip(mine["all_pts_preds"], ref_pts, strict=True)
    ]
    bev = None
    if "bev_embed" in reference:
        bev = float(np.abs(mine["bev_embed"] - reference["bev_embed"]).max())
    k = len(reference["final_scores"])
    ours = set(
        zip(mine["final_query_index"][:k].tolist(), mine["final_labels"][:k].tolist(), strict=True)
    )
    ref_pairs = set(
        zip(
            reference["final_query_index"].tolist(),
            reference["final_labels"].tolist(),
            strict=True,
        )
    )
    agree = len(ours & ref_pairs)
    kth = float(np.min(reference["final_scores"]))
    # Scores of our pairs that the reference left out, from our own final layer.
    last = 1.0 / (1.0 + np.exp(-mine["all_cls_scores"][-1, 0]))
    swaps = sum(1 for q, lab in ours - ref_pairs if abs(last[q, lab] - kth) <= tolerances["score"])
    return CheckReport(config, logits, points, bev, agree, k, swaps, dict(tolerances))


def check(
    converted: str | Path,
    inputs: str | Path,
    reference: str | Path,
    dump: str | Path | None = None,
    tolerances: dict[str, float] | None = None,
) -> CheckReport:
    """Run a converted checkpoint in fp32 on reference inputs and compare (``CheckReport``)."""
    tol = {
        "logits": LOGITS_TOLERANCE,
        "points": POINTS_TOLERANCE,
        "bev": BEV_TOLERANCE,
        "score": SCORE_TOLERANCE,
    }
    tol.update(tolerances or {})
    model = load_converted(converted)
    given = read_arrays(inputs)
    missing = [k for k in ("images", "lidar2img") if k not in given]
    if missing:
        msg = f"{inputs} lacks {', '.join(missing)}"
        raise ReferenceFileError(msg)
    print(f"running MapTR-{model.config.name} (fp32) on {inputs} ...", file=sys.stderr)
    mine = run_reference_inputs(model, given)
    if dump is not None:
        np.savez(dump, **mine)
    ref = read_arrays(reference)
    return compare(mine, ref, model.config.name, tol)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line; exit 0 on success, 1 when the check fails, 2 on bad input."""
    parser = argparse.ArgumentParser(
        prog="maptr-convert",
        description="Convert an official MapTR checkpoint (nano, tiny) to maptr_ros, or check a "
        "converted one against the reference network's outputs.",
    )
    parser.add_argument("official", nargs="?", type=Path, help="official .pth checkpoint")
    parser.add_argument("--out", type=Path, help="maptr_ros checkpoint to write")
    parser.add_argument(
        "--config",
        help="force the config (maptr_nano_r18_110e / nano, maptr_tiny_r50_24e / tiny)",
    )
    parser.add_argument("--check", type=Path, metavar="OURS.pt", help="converted checkpoint")
    parser.add_argument("--inputs", type=Path, help="reference inputs (.npz)")
    parser.add_argument("--reference", type=Path, help="reference outputs (.npz)")
    parser.add_argument("--dump", type=Path, help="write this network's outputs (.npz)")
    parser.add_argument("--json", type=Path, help="write the check report (.json)")
    for name, default in (
        ("logits", LOGITS_TOLERANCE),
        ("points", POINTS_TOLERANCE),
        ("bev", BEV_TOLERANCE),
    ):
        parser.add_argument(f"--{name}-tolerance", type=float, default=default)
    args = parser.parse_args(argv)
    try:
        if args.check is not None:
            if args.inputs is None or args.reference is None:
                parser.error("--check needs --inputs and --reference")
            report = check(
                args.check,
                args.inputs,
                args.reference,
                args.dump,
                {
                    "logits": args.logits_tolerance,
                    "points": args.points_tolerance,
                    "bev": args.bev_tolerance,
                },
            )
            print(report.table())
            if args.json is not None:
                args.json.write_text(json.dumps({**asdict(report), "passed": report.passed}))
            return 0 if report.passed else 1
        if args.official is None or args.out is None:
            parser.error("give OFFICIAL.pth --out OURS.pt (or --check OURS.pt ...)")
        origin = convert(args.official, args.out, args.config)
    except MaptrError as exc:
        return report_error("maptr-convert", exc)
    print(f"{args.official} ({origin['official']}) -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
