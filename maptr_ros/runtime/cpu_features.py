"""What this CPU can do for the network's matrix products: its model name and matrix
extensions, read from ``/proc/cpuinfo`` at run time.

Machines differ (a Xeon with AMX here, an EPYC with AVX-512-BF16 and VNNI but no AMX
elsewhere), so every speed path is chosen from a ``CpuFeatures`` value, and tests pass one
explicitly to check that the choice follows the features.
"""

from __future__ import annotations

import functools
import platform
from dataclasses import dataclass
from pathlib import Path

#: The matrix extensions that decide the paths, as ``/proc/cpuinfo`` spells their flags.
MATRIX_FLAGS: dict[str, str] = {
    "amx_bf16": "AMX-BF16",
    "amx_int8": "AMX-INT8",
    "avx512_bf16": "AVX-512-BF16",
    "avx512_vnni": "AVX-512-VNNI",
    "avx_vnni": "AVX-VNNI",
}
CPUINFO = Path("/proc/cpuinfo")


@dataclass(frozen=True)
class CpuFeatures:
    """A CPU's model name and instruction-set flags (lower case, as in ``/proc/cpuinfo``)."""

    model: str
    flags: frozenset[str]

    @property
    def native_bf16(self) -> bool:
        """bf16 dot products in hardware (AVX-512-BF16 or AMX-BF16): bf16 autocast pays."""
        return bool(self.flags & {"avx512_bf16", "amx_bf16"})

    @property
    def int8_dot(self) -> bool:
        """int8 dot products with int32 accumulation in one instruction (VNNI or AMX-INT8):
        int8 convolutions are exact in their accumulators and several times faster than fp32."""
        return bool(self.flags & {"amx_int8", "avx512_vnni", "avx_vnni"})

    @property
    def int8_kernels(self) -> bool:
        """x86 int8 kernels that beat fp32: VNNI or AMX-INT8 (``int8_dot``), or AVX2, whose
        pairs of u8 x s8 products are summed in 16 bits and saturate unless the activations
        keep to 7 bits (``reduce_range``); with that they still run about twice as fast as
        fp32 convolutions."""
        return self.int8_dot or "avx2" in self.flags

    @property
    def amx(self) -> bool:
        """Intel AMX tile units (bf16 or int8)."""
        return bool(self.flags & {"amx_bf16", "amx_int8"})

    def matrix_extensions(self) -> list[str]:
        """The present matrix extensions by name, e.g. ``["AMX-BF16", "AVX-512-VNNI"]``."""
        return [name for flag, name in MATRIX_FLAGS.items() if flag in self.flags]

    def describe(self) -> str:
        """One line: model and matrix extensions."""
        extensions = ", ".join(self.matrix_extensions()) or "no bf16/int8 matrix extensions"
        return f"{self.model} ({extensions})"


def parse_cpuinfo(text: str) -> CpuFeatures:
    """Features from the text of ``/proc/cpuinfo`` (the first processor's entries)."""
    model, flags = "", frozenset[str]()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and not model:
            model = value.strip()
        elif key in ("flags", "Features") and not flags:
            flags = frozenset(value.split())
    return CpuFeatures(model or platform.processor() or "unknown CPU", flags)


@functools.cache
def detect_cpu_features() -> CpuFeatures:
    """This machine's features (empty flags where ``/proc/cpuinfo`` cannot be read)."""
    try:
        return parse_cpuinfo(CPUINFO.read_text())
    except OSError:
        return CpuFeatures(platform.processor() or "unknown CPU", frozenset())
