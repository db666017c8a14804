"""The machine's own peak rates for the kernels the network runs, measured in the process
that runs the network (same threads, same cores, same load).

``measure_peaks`` times, for fp32, bf16 and int8:

- ``gemm``: a square matrix product (``torch.matmul``; int8: the quantised ``Linear`` of
  ``torch.ao.nn.quantized`` on the oneDNN engine, the int8 path's);
- ``conv``: a 3x3 convolution of 128 to 128 channels on six 48 x 80 maps, channels-last
  (a ResNet stage-2 layer at about nano's size; bf16 with bf16 weights; int8: the
  quantised ``Conv2d``).

Each figure is the best of repeated calls within a time budget (a peak is the fastest the
machine did, not a typical time), in GFLOP/s: 2 x multiply-accumulates per second, int8
counted the same way.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch.ao.nn import quantized as nnq

from maptr_ros.runtime.quantize import ENGINE

PRECISIONS: tuple[str, ...] = ("fp32", "bf16", "int8")
KINDS: tuple[str, ...] = ("gemm", "conv")
#: Square GEMM sizes tried (the best counts); 2 x n^3 FLOPs each.
GEMM_SIZES: tuple[int, ...] = (1024, 2048)
#: Convolution input ``(N, C, H, W)`` (3x3, C to C channels, padding 1).
CONV_SHAPE: tuple[int, int, int, int] = (6, 128, 48, 80)


@dataclass(frozen=True)
class Peak:
    """One measured peak: ``kind`` (gemm, conv), ``precision``, GFLOP/s (None: could not
    run here, ``error`` says why)."""

    kind: str
    precision: str
    gflops: float | None
    error: str | None = None


def best_seconds(fn: Callable[[], object], budget_s: float, min_calls: int = 2) -> float:
    """Fastest of repeated calls of ``fn`` (one untimed call first) within ``budget_s``."""
    fn()
    best, spent, calls = float("inf"), 0.0, 0
    while calls < min_calls or spent < budget_s:
        start = time.perf_counter()
        fn()
        took = time.perf_counter() - start
        best, spent, calls = min(best, took), spent + took, calls + 1
    return best


def _gemm(precision: str, n: int) -> Callable[[], object]:
    gen = torch.Generator().manual_seed(n)
    a, b = torch.randn(n, n, generator=gen), torch.randn(n, n, generator=gen)
    if precision == "int8":
        linear = nnq.Linear(n, n)
        linear.set_weight_bias(torch.quantize_per_tensor(b, 0.05, 0, torch.qint8), None)
        x = torch.quantize_per_tensor(a.abs(), 0.05, 0, torch.quint8)
        return lambda: linear(x)
    if precision == "bf16":
        a, b = a.bfloat16(), b.bfloat16()
    return lambda: torch.matmul(a, b)


def _conv(precision: str) -> Callable[[], object]:
    n, c, h, w = CONV_SHAPE
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(n, c, h, w, generator=gen).contiguous(memory_format=torch.channels_last)
    weight = torch.randn(c, c, 3, 3, generator=gen) * 0.05
    if precision == "int8":
        conv = nnq.Conv2d(c, c, 3, padding=1)
        conv.set_weight_bias(torch.quantize_per_tensor(weight, 0.002, 0, torch.qint8), None)
        xq = torch.quantize_per_tensor(x.abs(), 0.05, 0, torch.quint8)
        return lambda: conv(xq)
    dense = torch.nn.Conv2d(c, c, 3, padding=1, bias=False)
    dense.weight.data = weight.contiguous(memory_format=torch.channels_last)
    if precision == "bf16":
        dense, x = dense.bfloat16(), x.bfloat16()
    return lambda: dense(x)


def conv_flops() -> int:
    """FLOPs of one call of the peak convolution."""
    n, c, h, w = CONV_SHAPE
    return 2 * n * h * w * c * c * 9


def measure_peaks(budget_s: float = 0.3) -> dict[str, Peak]:
    """Peaks keyed ``"gemm-fp32"``, ``"conv-int8"``, ... (``budget_s`` per kernel and size)."""
    peaks: dict[str, Peak] = {}
    engine = torch.backends.quantized.engine
    with torch.inference_mode(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.ao's deprecation notices
        if ENGINE in torch.backends.quantized.supported_engines:
            torch.backends.quantized.engine = ENGINE
        try:
            for precision in PRECISIONS:
                for kind in KINDS:
                    peaks[f"{kind}-{precision}"] = _measure(kind, precision, budget_s)
        finally:
            torch.backends.quantized.engine = engine
    return peaks


def _measure(kind: str, precision: str, budget_s: float) -> Peak:
    try:
        if kind == "conv":
            rate = conv_flops() / best_seconds(_conv(precision), budget_s)
        else:
            rate = _gemm_rate(precision, budget_s)
    except (RuntimeError, NotImplementedError) as exc:  # e.g. no int8 engine on this CPU
        return Peak(kind, precision, None, f"{type(exc).__name__}: {exc}".splitlines()[0])
    return Peak(kind, precision, rate / 1e9)


def _gemm_rate(precision: str, budget_s: float) -> float:
    """Best FLOP/s over ``GEMM_SIZES``, smallest first, stopping after a size whose best call
    took longer than the budget: a kernel that slow (bf16 emulated on a CPU without native
    bf16: about 1 GFLOP/s, 17 s per 2048 call) gains nothing from a larger size."""
    rate = 0.0
    for n in GEMM_SIZES:
        seconds = best_seconds(_gemm(precision, n), budget_s)
        rate = max(rate, 2 * n**3 / seconds)
        if seconds > budget_s:
            break
    return rate


def format_peaks(peaks: dict[str, Peak], threads: int) -> str:
    """``peaks (GFLOP/s, N threads): gemm fp32 98, bf16 1220, int8 247; conv ...``."""
    parts = []
    for kind in KINDS:
        cells = []
        for precision in PRECISIONS:
            peak = peaks.get(f"{kind}-{precision}")
            value = "n/a" if peak is None or peak.gflops is None else f"{peak.gflops:.0f}"
            cells.append(f"{precision} {value}")
        parts.append(f"{kind} " + ", ".join(cells))
    return f"machine peaks (GFLOP/s, {threads} threads): " + "; ".join(parts)
