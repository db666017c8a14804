"""Times nano's modules that the fused CPU kernels serve (the encoder's temporal
self-attention and GKT cross-attention, ``reference`` and ``masked``, one decoder
cross-attention and self-attention) with the kernels and with the PyTorch sampling, in fp32
and under bf16 autocast, interleaved, medians in ms (the self-attention kernel is bf16 only:
its fp32 row times PyTorch twice).

Usage: ``python scripts/bench_kernels.py [--repeats 20] [--threads N]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from maptr_ros.model import build_model, get_config
from maptr_ros.model.example_inputs import example_inputs
from maptr_ros.model.kernels import extension, pytorch_sampling


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--threads", type=int)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if extension() is None:
        return 1
    torch.manual_seed(0)
    config = get_config("nano")
    model = build_model(config).eval()
    layer, dec = model.encoder.layers[0], model.decoder.layers[0]
    masked = build_model(config.replace(gkt_sampling="masked")).eval()
    masked_gkt = masked.encoder.layers[0].cross_attn
    cells, c = config.bev_h * config.bev_w, config.embed_dims
    q = config.num_queries * config.num_points
    query, pos = torch.randn(1, cells, c), torch.randn(1, cells, c)
    ref = torch.rand(1, cells, 2)
    features = torch.randn(1, 6, c, *config.feature_size)
    _, lidar2img = example_inputs(config)
    bev = torch.randn(1, c, config.bev_h, config.bev_w)
    dq, dpos, dref = torch.randn(1, q, c), torch.randn(1, q, c), torch.rand(1, q, 2)
    cases = {
        "encoder temporal self-attention": lambda: layer.self_attn(
            query, pos, (config.bev_h, config.bev_w), ref
        ),
        "encoder GKT cross-attention": lambda: layer.cross_attn(
            query, pos, features, lidar2img, config.input_size
        ),
        "encoder GKT cross-attention, masked": lambda: masked_gkt(
            query, pos, features, lidar2img, config.input_size
        ),
        "decoder cross-attention (1 layer)": lambda: dec.cross_attn(dq, dpos, bev, dref),
        "decoder self-attention (1 layer)": lambda: dec.self_attn(dq, dpos),
    }
    print(f"nano sampling modules, {torch.get_num_threads()} threads, median ms")
    print(f"{'module':<36}{'precision':>10}{'pytorch':>10}{'fused':>10}{'ratio':>8}")
    for name, fn in cases.items():
        for precision in ("fp32", "bf16"):
            times: dict[bool, list[float]] = {False: [], True: []}
            autocast = torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16")
            with torch.no_grad(), autocast:
                for _ in range(args.repeats + 2):
                    for fused in (False, True):
                        with pytorch_sampling(active=not fused):
                            start = time.perf_counter()
                            fn()
                            times[fused].append(time.perf_counter() - start)
            slow, fast = (statistics.median(times[k][2:]) * 1e3 for k in (False, True))
            print(f"{name:<36}{precision:>10}{slow:>10.2f}{fast:>10.2f}{slow / fast:>7.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
