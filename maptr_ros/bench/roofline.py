"""How close each stage of a path comes to what the machine itself can do: its achieved
rate (the stage's FLOPs over its time) and that rate as a fraction of the matching peak of
``maptr_ros.bench.machine_peaks`` measured in the same run.

The matching peak is the kernel kind the stage's FLOPs are mostly made of (convolutions in
the backbone and neck, matrix products in the encoder and decoder) in the precision the path
runs that stage in (the ``int8`` path: int8 backbone and neck, its float precision for the
rest). FLOPs come from ``maptr_ros.bench.flops.count_flops`` (matmuls, convolutions and
attention as 2 x multiply-accumulates; elementwise work, ``grid_sample`` and scatters are
not counted, so a stage dominated by them shows a low fraction).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from maptr_ros.bench.machine_peaks import Peak

#: The network stages with FLOPs, and the kernel kind that dominates each.
STAGE_KIND: dict[str, str] = {
    "backbone+neck": "conv",
    "encoder": "gemm",
    "decoder": "gemm",
}


@dataclass(frozen=True)
class StageRate:
    """A stage's achieved GFLOP/s, the peak it is compared with (key and GFLOP/s) and the
    fraction of that peak (None where the peak could not be measured)."""

    gflops: float
    peak_key: str
    peak_gflops: float | None

    @property
    def fraction(self) -> float | None:
        """Achieved over peak."""
        if not self.peak_gflops:
            return None
        return self.gflops / self.peak_gflops


def stage_precisions(backend: str, precision: str) -> dict[str, str]:
    """The precision each network stage runs in on a path."""
    out = dict.fromkeys(STAGE_KIND, precision)
    if backend == "int8":
        out["backbone+neck"] = "int8"
    return out


def stage_rates(
    stage_ms: Mapping[str, float],
    flops: Mapping[str, int],
    precisions: Mapping[str, str],
    peaks: Mapping[str, Peak],
) -> dict[str, StageRate]:
    """Achieved rate and fraction of peak of every network stage that has a time.

    Args:
        stage_ms: milliseconds per stage (``STAGE_KIND`` names; others are ignored).
        flops: FLOPs per stage for one frame.
        precisions: ``stage_precisions`` of the path.
        peaks: ``measure_peaks`` of the same run.
    """
    rates = {}
    for name, kind in STAGE_KIND.items():
        ms = stage_ms.get(name)
        if not ms or name not in flops:
            continue
        key = f"{kind}-{precisions[name]}"
        peak = peaks.get(key)
        rates[name] = StageRate(
            flops[name] / (ms * 1e-3) / 1e9, key, peak.gflops if peak is not None else None
        )
    return rates


def format_rates(name: str, rates: Mapping[str, StageRate], width: int = 18) -> str:
    """One table row: per stage ``GFLOP/s (fraction of peak-key)``."""
    cells = []
    for stage in STAGE_KIND:
        rate = rates.get(stage)
        if rate is None:
            cells.append(f"{'':>26}")
            continue
        share = "n/a" if rate.fraction is None else f"{100 * rate.fraction:.0f}%"
        cells.append(f"{rate.gflops:>7.0f} ({share:>4} {rate.peak_key:<9})".rjust(26))
    return f"{name:<{width}}" + "".join(cells)


def rates_header(width: int = 18) -> str:
    """Header of the ``format_rates`` table."""
    return f"{'path':<{width}}" + "".join(
        f"{stage + ' GFLOP/s (% peak)':>26}" for stage in STAGE_KIND
    )
