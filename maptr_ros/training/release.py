"""Turn a training checkpoint into a shippable model file: weights and config only (no
optimiser state), floating-point weights stored as fp16 (half the size; the ``Predictor``
loads them into its fp32 or bf16 network).

    python -m maptr_ros.training.release RUN/best.pt models/maptr_default.pt
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from maptr_ros.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from maptr_ros.model.from_checkpoint import checkpoint_config

#: Keys of a training checkpoint that a released model keeps.
KEPT_KEYS: tuple[str, ...] = ("format_version", "config", "class_names", "normalization")


def release_payload(
    ckpt: dict[str, Any], half: bool = True, path: str | Path = "in memory"
) -> dict[str, Any]:
    """The inference part of a checkpoint, with fp16 floating-point weights if ``half``.

    The training-only parts are dropped: the one-to-many instance queries (rows past
    ``num_queries`` of the instance embedding) and the dense heads; the config says so
    (``MapTRConfig.for_inference``). Also records where it came from: ``release = {step,
    epoch, best_map, train_config}``. ``path`` names the checkpoint in error messages.
    """
    config = checkpoint_config(ckpt, path)
    weights = {}
    for key, value in ckpt["model"].items():
        if key.startswith("dense_heads."):
            continue
        kept = value[: config.num_queries] if key == "decoder.instance_embedding.weight" else value
        weights[key] = kept.half() if half and kept.is_floating_point() else kept
    payload = {k: ckpt[k] for k in KEPT_KEYS if k in ckpt}
    payload["config"] = dataclasses.asdict(config.for_inference())
    payload["model"] = weights
    state = ckpt.get("state", {})
    payload["release"] = {
        "step": int(state.get("step", ckpt.get("step", 0))),
        "epoch": int(state.get("epoch", ckpt.get("epoch", 0))),
        "best_map": float(state.get("best_map") or ckpt.get("best_map") or 0.0),
        "train_config": ckpt.get("train_config", {}),
        "weights_dtype": "float16" if half else "float32",
    }
    return payload


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``python -m maptr_ros.training.release CHECKPOINT OUT``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path, help="a checkpoint written by maptr-train")
    parser.add_argument("out", type=Path, help="the model file to write")
    parser.add_argument("--fp32", action="store_true", help="keep fp32 weights")
    args = parser.parse_args(argv)
    try:
        ckpt = load_checkpoint(args.checkpoint)
        payload = release_payload(ckpt, half=not args.fp32, path=args.checkpoint)
    except CheckpointError as exc:
        print(f"release: {exc}", file=sys.stderr)
        return 1
    save_checkpoint(args.out, payload)
    size = args.out.stat().st_size / 1e6
    print(f"wrote {args.out} ({size:.1f} MB, from {args.checkpoint})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
