"""Turn a training checkpoint into a shippable model file: weights and config only (no
optimiser state), floating-point weights stored as fp16 (half the size; the ``Predictor``
loads them into its fp32 or bf16 network). The training-only weights (dense heads, the
one-to-many queries) are kept apart under ``training_weights``, which inference never
reads, so that ``maptr-train --init-weights MODEL`` carries them on (``--drop-training-weights``
leaves them out).

    python -m maptr_ros.training.release RUN/best.pt models/maptr_default.pt
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from maptr_ros.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from maptr_ros.model.from_checkpoint import checkpoint_config
from maptr_ros.model.maptr import DENSE_HEADS_PREFIX

#: Keys of a training checkpoint that a released model keeps.
KEPT_KEYS: tuple[str, ...] = (
    "format_version",
    "config",
    "class_names",
    "normalization",
    "bev_frame",
    "rig",
)


def release_payload(
    ckpt: dict[str, Any],
    half: bool = True,
    path: str | Path = "in memory",
    keep_training_weights: bool = True,
) -> dict[str, Any]:
    """The inference part of a checkpoint, with fp16 floating-point weights if ``half``.

    The network under ``model`` lacks the training-only parts: the one-to-many instance
    queries (rows past ``num_queries`` of the instance embedding) and the dense heads; the
    config says so (``MapTRConfig.for_inference``). If ``keep_training_weights``, those parts
    go under ``training_weights`` (the full instance embedding, the dense heads) for a later
    ``--init-weights``. Also records where it came from: ``release = {step, epoch, best_map,
    train_config}``. ``path`` names the checkpoint in error messages.
    """
    config = checkpoint_config(ckpt, path)

    def stored(value: torch.Tensor) -> torch.Tensor:
        return value.half() if half and value.is_floating_point() else value

    weights, training_weights = {}, {}
    for key, value in ckpt["model"].items():
        if key.startswith(DENSE_HEADS_PREFIX):
            training_weights[key] = stored(value)
            continue
        kept = value
        if key == "decoder.instance_embedding.weight" and value.shape[0] > config.num_queries:
            training_weights[key] = stored(value)
            kept = value[: config.num_queries]
        weights[key] = stored(kept)
    payload = {k: ckpt[k] for k in KEPT_KEYS if k in ckpt}
    payload["config"] = dataclasses.asdict(config.for_inference())
    payload["model"] = weights
    if keep_training_weights and training_weights:
        payload["training_weights"] = training_weights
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
    parser.add_argument(
        "--drop-training-weights",
        action="store_true",
        help="leave out the dense heads and one-to-many queries (kept by default for a "
        "later --init-weights; inference never reads them)",
    )
    args = parser.parse_args(argv)
    try:
        ckpt = load_checkpoint(args.checkpoint)
        payload = release_payload(
            ckpt,
            half=not args.fp32,
            path=args.checkpoint,
            keep_training_weights=not args.drop_training_weights,
        )
    except CheckpointError as exc:
        print(f"release: {exc}", file=sys.stderr)
        return 1
    save_checkpoint(args.out, payload)
    size = args.out.stat().st_size / 1e6
    print(f"wrote {args.out} ({size:.1f} MB, from {args.checkpoint})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
