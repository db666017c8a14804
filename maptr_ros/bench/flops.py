"""Print each network config's size, parameter count and FLOPs per frame; optionally time it.

Usage: ``python -m maptr_ros.bench.flops [--configs nano tiny small] [--time]``.

FLOPs are counted with ``torch.utils.flop_counter.FlopCounterMode`` on a meta-device model
(no memory, no compute) for one frame of all cameras: matmuls, convolutions and attention,
as 2 x multiply-accumulates. Elementwise work, ``grid_sample`` and scatters are not counted.
"""

from __future__ import annotations

import argparse
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from maptr_ros.model.config import CONFIGS, MapTRConfig, get_config
from maptr_ros.model.example_inputs import example_inputs
from maptr_ros.model.maptr import MapTR, build_model


def count_parameters(model: torch.nn.Module) -> dict[str, int]:
    """Parameters per top-level part and in total."""
    counts = {
        name: sum(p.numel() for p in child.parameters()) for name, child in model.named_children()
    }
    counts["total"] = sum(p.numel() for p in model.parameters())
    return counts


def count_flops(config: MapTRConfig) -> dict[str, int]:
    """FLOPs of one frame per part (backbone+neck, encoder, decoder) and in total."""
    with torch.device("meta"):
        model = build_model(config).eval()
    images, lidar2img = example_inputs(config, device="meta")
    counter = FlopCounterMode(display=False)
    # Not under no_grad: the counter's module tracker expects autograd graphs.
    with counter:
        model(images, lidar2img)
    per_module = counter.get_flop_counts()
    parts = {
        "backbone+neck": per_module.get("MapTR.backbone", {}),
        "encoder": per_module.get("MapTR.encoder", {}),
        "decoder": per_module.get("MapTR.decoder", {}),
    }
    flops = {name: int(sum(ops.values())) for name, ops in parts.items()}
    neck = per_module.get("MapTR.neck", {})
    flops["backbone+neck"] += int(sum(neck.values()))
    flops["total"] = int(counter.get_total_flops())
    return flops


def time_forward(
    model: MapTR, bf16: bool, repeats: int = 5, backward: bool = False, batch: int = 1
) -> float:
    """Median seconds of a forward (and backward) on CPU, channels-last, after a warm-up."""
    images, lidar2img = example_inputs(model.config, batch)
    model = model.to(memory_format=torch.channels_last).train(backward)
    times = []
    for i in range(repeats + 1):
        start = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            if backward:
                cls_logits, pts = model(images, lidar2img)
                (cls_logits.float().sum() + pts.sum()).backward()
            else:
                with torch.no_grad():
                    model(images, lidar2img)
        if i:
            times.append(time.perf_counter() - start)
    model.zero_grad(set_to_none=True)
    return sorted(times)[len(times) // 2]


def main(argv: list[str] | None = None) -> None:
    """Print the table of configs; with ``--time`` also CPU forward times."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    group = parser.add_argument_group("timing")
    group.add_argument("--time", action="store_true", help="time forward passes on this CPU")
    group.add_argument("--train", action="store_true", help="also time forward+backward")
    group.add_argument("--batch", type=int, default=2, help="batch for --train timing")
    group.add_argument("--repeats", type=int, default=5, help="timed repetitions")
    args = parser.parse_args(argv)

    header = (
        "| config | backbone | input (H x W) | BEV | queries | dec layers | params (M) "
        "| GFLOPs/frame (bb+neck / enc / dec) |"
    )
    print(header)
    print("|" + "---|" * 8)
    for name in args.configs:
        config = get_config(name)
        with torch.device("meta"):
            params = count_parameters(build_model(config))["total"]
        flops = count_flops(config)
        g = {k: v / 1e9 for k, v in flops.items()}
        print(
            f"| {name} | R{config.backbone_depth}"
            f"{'' if config.backbone_stages == 4 else f' ({config.backbone_stages} stages)'} | "
            f"{config.num_cameras} x "
            f"{config.input_size[0]} x {config.input_size[1]} | {config.bev_h} x {config.bev_w} "
            f"x {config.embed_dims} | {config.num_queries} x {config.num_points} "
            f"| {config.num_decoder_layers} | {params / 1e6:.2f} | {g['total']:.1f} "
            f"({g['backbone+neck']:.1f} / {g['encoder']:.1f} / {g['decoder']:.1f}) |"
        )
    if not args.time:
        return
    print(f"\nCPU times, {torch.get_num_threads()} threads, median of {args.repeats}:")
    for name in args.configs:
        torch.manual_seed(0)
        model = build_model(name)
        fp32 = time_forward(model, bf16=False, repeats=args.repeats)
        bf16 = time_forward(model, bf16=True, repeats=args.repeats)
        line = f"{name}: forward fp32 {fp32 * 1e3:.0f} ms, bf16 {bf16 * 1e3:.0f} ms"
        if args.train:
            b = args.batch
            train32 = time_forward(model, False, args.repeats, backward=True, batch=b) / b
            train16 = time_forward(model, True, args.repeats, backward=True, batch=b) / b
            line += (
                f"; fwd+bwd per sample (batch {b}) fp32 {train32 * 1e3:.0f} ms,"
                f" bf16 {train16 * 1e3:.0f} ms"
            )
        print(line, flush=True)


if __name__ == "__main__":
    main()
