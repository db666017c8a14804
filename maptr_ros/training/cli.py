"""``maptr-train``: train MapTR on a dataset in the nuScenes layout (real or synthetic).

Examples::

    maptr-train --config nano --dataroot data/nuscenes --out runs/nano
    maptr-train --out runs/nano --resume            # continue exactly where it stopped
    maptr-train --out runs/nano --history           # validation mAP and hours per epoch
    maptr-train ... --dataroot data/a --extra-train-root data/b   # train on a's and b's train
    maptr-synth --rig config/rigs/four_cam_robot.yaml --out data/robot --scenes 40
    maptr-train --config small --dataroot data/robot --version v1.0-synth \
        --rig config/rigs/four_cam_robot.yaml --init-weights models/maptr_default.pt --out runs/r
    torchrun --nproc-per-node 4 -m maptr_ros.training.cli --config nano ...   # multi-GPU
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from maptr_ros.camera.rig_calibration import load_rig
from maptr_ros.checkpoint import load_checkpoint
from maptr_ros.errors import MaptrError, report_error
from maptr_ros.training.config import PERMUTATION_GROUPS, PRECISIONS, TrainConfig, TrainConfigError
from maptr_ros.training.metrics import METRICS_FILE, epoch_history, format_history, read_metrics
from maptr_ros.training.trainer import fit

#: CLI flag destinations that map onto ``TrainConfig`` fields of another name.
_RENAMED = {"config": "model"}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (flags left out keep the config's or the checkpoint's value)."""
    p = argparse.ArgumentParser(
        prog="maptr-train",
        description="Train MapTR. Run under torchrun for several processes (DDP).",
        argument_default=argparse.SUPPRESS,
    )
    _add_run_flags(p.add_argument_group("run"))
    _add_data_flags(p.add_argument_group("data"))
    opt = p.add_argument_group("optimisation")
    _add_optimisation_flags(opt)
    _add_loss_flags(p.add_argument_group("losses"))
    _add_aid_flags(p.add_argument_group("training aids (MapTRv2)"))
    _add_logging_flags(p.add_argument_group("logging and checkpoints"))
    # added last, so that it comes last in the usage line
    opt.add_argument(
        "--max-steps", type=int, help="schedule length in steps, instead of whole epochs"
    )
    return p


def _add_run_flags(run: argparse._ArgumentGroup) -> None:
    """The run: data roots, run directory, resume, device, seed."""
    run.add_argument("--config", help="model config: nano, tiny or small (default nano)")
    run.add_argument("--dataroot", help="dataset root in the nuScenes layout")
    run.add_argument(
        "--extra-train-root",
        dest="extra_train_dataroots",
        action="append",
        metavar="DIR",
        help="another dataset root whose training split joins training (repeatable; "
        "validation stays on --dataroot)",
    )
    run.add_argument("--out", required=True, help="run directory (checkpoints, metrics, plot)")
    run.add_argument(
        "--resume",
        action="store_true",
        default=False,
        help="continue from OUT/last.pt; unset flags keep the checkpoint's values",
    )
    run.add_argument(
        "--history",
        action="store_true",
        default=False,
        help="print OUT's validation mAP and training hours per epoch, and exit",
    )
    run.add_argument(
        "--init-weights",
        help="start from this checkpoint's weights (new optimiser and schedule)",
    )
    run.add_argument(
        "--rig",
        metavar="RIG.yaml",
        help="train for this rig's cameras (a rig file: config/rigs/, maptr-bag calibration); "
        "default nuScenes' six. With --init-weights of another rig, the per-camera weights "
        "of cameras the checkpoint lacks start fresh (said on stderr)",
    )
    run.add_argument("--device", help="auto (default), cpu, cuda or cuda:N")
    run.add_argument("--seed", type=int, help="seed of weights, data order, dropout (0)")


def _add_data_flags(data: argparse._ArgumentGroup) -> None:
    """Data loading and augmentation."""
    data.add_argument("--version", help="dataset version folder (default v1.0-trainval)")
    data.add_argument("--train-split", help="training split (default train)")
    data.add_argument("--val-split", help="validation split (default val; '' disables)")
    data.add_argument("--workers", dest="num_workers", type=int, help="loader workers (2)")
    data.add_argument(
        "--augment",
        action=argparse.BooleanOptionalAction,
        help="photometric distortion and GridMask on training images (default on)",
    )
    data.add_argument(
        "--camera-robust",
        action=argparse.BooleanOptionalAction,
        help="with --augment, also the camera-appearance augmentations: source resolution, "
        "JPEG quality, blur, exposure, white balance, noise (default off; docs/training.md)",
    )
    data.add_argument(
        "--permutation-group",
        choices=PERMUTATION_GROUPS,
        help="GT orders of polygons: full (paper, default), v2 (reference), fixed (ablation)",
    )


def _add_optimisation_flags(opt: argparse._ArgumentGroup) -> None:
    """Optimisation: schedule, batch, learning rate, precision, BatchNorm."""
    opt.add_argument("--epochs", type=int, help="epochs (default 24)")
    opt.add_argument("--batch-size", type=int, help="samples per process and micro-batch (2)")
    opt.add_argument("--accum", type=int, help="micro-batches per optimiser step (1)")
    opt.add_argument("--lr", type=float, help="base lr (default: 4e-3 nano/small, 6e-4 tiny)")
    opt.add_argument("--weight-decay", type=float, help="AdamW weight decay (0.01)")
    opt.add_argument("--backbone-lr-mult", type=float, help="backbone lr factor (0.1)")
    opt.add_argument("--grad-clip", type=float, help="max gradient norm, 0 = off (50)")
    opt.add_argument("--warmup-steps", type=int, help="linear warm-up steps (500)")
    opt.add_argument("--precision", choices=PRECISIONS, help="mixed precision (auto)")
    opt.add_argument("--dropout", type=float, help="override the model's dropout")
    opt.add_argument(
        "--freeze-bn",
        dest="freeze_backbone_bn",
        action=argparse.BooleanOptionalAction,
        help="freeze backbone BatchNorm (default: the model config's choice)",
    )
    opt.add_argument(
        "--sync-bn",
        action=argparse.BooleanOptionalAction,
        help="SyncBatchNorm across CUDA ranks under DDP (default on)",
    )


def _add_loss_flags(loss: argparse._ArgumentGroup) -> None:
    """Loss weights."""
    loss.add_argument("--cls-weight", type=float, help="focal class weight (2)")
    loss.add_argument("--pts-weight", type=float, help="point L1 weight (5)")
    loss.add_argument("--dir-weight", type=float, help="edge direction weight (0.005)")


def _add_aid_flags(aids: argparse._ArgumentGroup) -> None:
    """MapTRv2's training aids."""
    aids.add_argument(
        "--one2many", type=int, help="extra one-to-many instance queries (0 = off; v2: 300)"
    )
    aids.add_argument("--one2many-k", type=int, help="GT repeats for them (6)")
    aids.add_argument("--one2many-weight", type=float, help="factor of their losses (1)")
    aids.add_argument(
        "--decoupled-attn",
        action="store_true",
        help="decoupled decoder self-attention (across, then within instances)",
    )
    aids.add_argument("--bev-seg-weight", type=float, help="BEV segmentation loss (0; v2: 1)")
    aids.add_argument("--pv-seg-weight", type=float, help="camera-view segmentation (0; v2: 2)")
    aids.add_argument("--depth-weight", type=float, help="depth loss (0; v2: 3)")


def _add_logging_flags(out: argparse._ArgumentGroup) -> None:
    """Logging, checkpoints and validation."""
    out.add_argument("--log-every", type=int, help="steps per metrics line (10)")
    out.add_argument("--ckpt-every", type=int, help="steps between last.pt saves (500)")
    out.add_argument("--keep-every", type=int, help="epochs between kept copies (0: none)")
    out.add_argument("--val-every", type=int, help="epochs between validations (1)")
    out.add_argument("--stop-after", type=int, help="stop after this many steps in total")


def config_from_args(args: argparse.Namespace) -> tuple[TrainConfig, bool]:
    """The run's ``TrainConfig`` and whether to resume; raises ValueError on bad input."""
    given: dict[str, Any] = {
        _RENAMED.get(k, k): v for k, v in vars(args).items() if k not in ("resume", "history")
    }
    resume = bool(args.resume)
    if resume:
        ckpt = load_checkpoint(Path(args.out) / "last.pt")
        stored = TrainConfig.from_dict(ckpt.get("train_config", {}))
        return dataclasses.replace(stored, **given), True
    if "dataroot" not in given:
        msg = "--dataroot is required for a new run"
        raise TrainConfigError(msg)
    return TrainConfig(**given), False


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``maptr-train``."""
    args = build_parser().parse_args(argv)
    if args.history:
        return print_history(Path(args.out))
    try:
        cfg, resume = config_from_args(args)
        if not resume and (Path(cfg.out) / "last.pt").exists():
            msg = f"{cfg.out} already holds a run; pass --resume or choose another --out"
            raise TrainConfigError(msg)
        for root in (cfg.dataroot, *cfg.extra_train_dataroots):
            if not Path(root).is_dir():
                msg = f"dataset root not found: {root}"
                raise TrainConfigError(msg)
        if cfg.rig:
            load_rig(cfg.rig)  # a bad rig file: one line now, not after the data is read
        run_dir = fit(cfg, resume=resume)
    except MaptrError as exc:
        return report_error("maptr-train", exc)
    print(f"run saved in {run_dir}")
    return 0


def print_history(run_dir: Path) -> int:
    """Print a run's per-epoch table from its metrics log (``--history``)."""
    path = run_dir / METRICS_FILE
    if not path.is_file():
        print(f"maptr-train: error: no {METRICS_FILE} in {run_dir}", file=sys.stderr)
        return 2
    history, median = epoch_history(read_metrics(path))
    if not history:
        print(f"maptr-train: error: {path} holds no validation yet", file=sys.stderr)
        return 2
    print(format_history(history, median))
    return 0


if __name__ == "__main__":
    sys.exit(main())
