"""Machine peaks (measured on a tiny budget) and the roofline arithmetic."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from maptr_ros.bench import machine_peaks
from maptr_ros.bench.machine_peaks import (
    KINDS,
    PRECISIONS,
    Peak,
    best_seconds,
    conv_flops,
    format_peaks,
    measure_peaks,
)
from maptr_ros.bench.roofline import format_rates, rates_header, stage_precisions, stage_rates


def test_every_peak_is_measured_here():
    peaks = measure_peaks(budget_s=0.01)
    assert set(peaks) == {f"{k}-{p}" for k in KINDS for p in PRECISIONS}
    for key in ("gemm-fp32", "gemm-bf16", "conv-fp32", "conv-bf16"):
        assert peaks[key].gflops is not None and peaks[key].gflops > 0, peaks[key]
    line = format_peaks(peaks, threads=2)
    assert line.startswith("machine peaks (GFLOP/s, 2 threads): gemm fp32 ")
    assert "conv" in line and "int8" in line
    assert conv_flops() == 2 * 6 * 48 * 80 * 128 * 128 * 9


def test_best_seconds_is_the_fastest_call(monkeypatch):
    """On a clock that only the calls move (a real one is moved by the machine's load too):
    the fastest timed call, after one untimed, at least ``min_calls`` and then on until the
    budget is spent."""
    clock = [0.0]
    durations = iter([9.0, 0.003, 0.001, 0.004, 0.002] + [0.003] * 100)
    calls = []

    def work() -> None:
        took = next(durations)
        calls.append(took)
        clock[0] += took

    monkeypatch.setattr(machine_peaks, "time", SimpleNamespace(perf_counter=lambda: clock[0]))
    assert best_seconds(work, budget_s=0.0, min_calls=4) == pytest.approx(0.001)
    assert len(calls) == 5  # the untimed first call (9 s, not counted) and four timed
    calls.clear()
    assert best_seconds(work, budget_s=0.01, min_calls=1) == pytest.approx(0.003)
    assert len(calls) == 1 + 4  # 4 calls of 3 ms spend the 10 ms budget


def test_stage_rates_divide_flops_by_time_and_by_the_matching_peak():
    peaks = {
        "conv-int8": Peak("conv", "int8", 1000.0),
        "gemm-bf16": Peak("gemm", "bf16", 800.0),
        "gemm-fp32": Peak("gemm", "fp32", None, "no"),
    }
    flops = {"backbone+neck": 20_000_000_000, "encoder": 4_000_000_000, "decoder": 8_000_000_000}
    ms = {"preprocess": 5.0, "backbone+neck": 40.0, "encoder": 10.0, "decoder": 20.0}
    precisions = stage_precisions("int8", "bf16")
    assert precisions == {"backbone+neck": "int8", "encoder": "bf16", "decoder": "bf16"}
    rates = stage_rates(ms, flops, precisions, peaks)
    assert set(rates) == {"backbone+neck", "encoder", "decoder"}
    assert rates["backbone+neck"].gflops == pytest.approx(500.0)
    assert rates["backbone+neck"].fraction == pytest.approx(0.5)
    assert rates["encoder"].peak_key == "gemm-bf16"
    assert rates["decoder"].fraction == pytest.approx(0.5)
    fp32 = stage_rates(ms, flops, stage_precisions("eager", "fp32"), peaks)
    assert fp32["decoder"].fraction is None and fp32["decoder"].peak_key == "gemm-fp32"
    row = format_rates("int8-bf16", rates)
    assert "50% conv-int8" in row and "n/a" not in row
    assert "n/a" in format_rates("eager-fp32", fp32)
    assert "backbone+neck GFLOP/s (% peak)" in rates_header()


def test_a_slow_gemm_is_not_timed_at_the_larger_sizes(monkeypatch):
    sizes = []

    def slow(fn, budget_s, min_calls=2):
        sizes.append(fn)
        return 10.0 * budget_s + 1.0

    monkeypatch.setattr(machine_peaks, "best_seconds", slow)
    peak = machine_peaks._measure("gemm", "bf16", budget_s=0.01)
    assert len(sizes) == 1 and peak.gflops is not None  # the first size only
    n = machine_peaks.GEMM_SIZES[0]
    assert peak.gflops == pytest.approx(2 * n**3 / (0.1 + 1.0) / 1e9)
