"""CPU features from /proc/cpuinfo text, and the execution path each feature set gets."""

from __future__ import annotations

import pytest
import torch

from maptr_ros.runtime.cpu_features import CpuFeatures, detect_cpu_features, parse_cpuinfo
from maptr_ros.runtime.execution_path import ExecutionPath, choose_path
from maptr_ros.runtime.predictor import resolve_path
from maptr_ros.runtime.quantize import int8_available

BASE = "fpu sse sse2 avx avx2 fma avx512f avx512bw avx512vl"
#: A Sapphire Rapids Xeon (AMX), a Zen 4 EPYC (AVX-512-BF16 and VNNI, no AMX), an Alder Lake
#: laptop (AVX-VNNI only), an older AVX2 server (no matrix extensions), a CPU with bf16 but no
#: VNNI, and an Arm server (no x86 int8 kernels at all).
XEON_AMX = CpuFeatures(
    "Intel(R) Xeon(R) Platinum 8480+",
    frozenset(f"{BASE} avx512_vnni avx_vnni avx512_bf16 amx_bf16 amx_int8 amx_tile".split()),
)
EPYC = CpuFeatures("AMD EPYC 9654", frozenset(f"{BASE} avx512_vnni avx512_bf16".split()))
ALDER_LAKE = CpuFeatures("12th Gen Intel(R) Core(TM) i7", frozenset(["avx", "avx2", "avx_vnni"]))
AVX2 = CpuFeatures("Intel(R) Xeon(R) CPU E5-2690 v4", frozenset(["avx", "avx2", "fma"]))
BF16_ONLY = CpuFeatures("hypothetical", frozenset(f"{BASE} avx512_bf16".split()))
ARM = CpuFeatures("Neoverse-V1", frozenset(["fp", "asimd", "aes", "sha2", "crc32"]))

CPUINFO = """processor\t: 0
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC 9R14 96-Core Processor
flags\t\t: fpu avx2 avx512f avx512_bf16 avx512_vnni
bogomips\t: 5200.00

processor\t: 1
model name\t: AMD EPYC 9R14 96-Core Processor
flags\t\t: fpu avx2 avx512f avx512_bf16 avx512_vnni
"""


def test_cpuinfo_text_gives_the_model_and_its_matrix_extensions():
    features = parse_cpuinfo(CPUINFO)
    assert features.model == "AMD EPYC 9R14 96-Core Processor"
    assert features.matrix_extensions() == ["AVX-512-BF16", "AVX-512-VNNI"]
    assert features.native_bf16 and features.int8_dot and not features.amx
    assert "AVX-512-BF16, AVX-512-VNNI" in features.describe()
    assert parse_cpuinfo("").flags == frozenset()
    assert "no bf16/int8 matrix extensions" in AVX2.describe()


def test_feature_properties_follow_the_flags():
    assert XEON_AMX.amx and XEON_AMX.native_bf16 and XEON_AMX.int8_dot
    assert ALDER_LAKE.int8_dot and not ALDER_LAKE.native_bf16
    assert BF16_ONLY.native_bf16 and not BF16_ONLY.int8_dot
    assert not (AVX2.int8_dot or AVX2.native_bf16 or AVX2.amx)
    assert AVX2.int8_kernels and XEON_AMX.int8_kernels and ALDER_LAKE.int8_kernels
    assert not (ARM.int8_dot or ARM.int8_kernels or ARM.native_bf16)
    assert XEON_AMX.matrix_extensions()[:2] == ["AMX-BF16", "AMX-INT8"]


def test_this_machine_is_read():
    features = detect_cpu_features()
    assert features.model
    assert isinstance(features.flags, frozenset)


@pytest.mark.parametrize(
    ("features", "want"),
    [
        (XEON_AMX, ExecutionPath("int8", "bf16")),
        (EPYC, ExecutionPath("int8", "bf16")),
        (ALDER_LAKE, ExecutionPath("int8", "fp32")),
        (BF16_ONLY, ExecutionPath("int8", "bf16")),  # AVX2 int8 kernels and native bf16
        (AVX2, ExecutionPath("int8", "fp32")),
        (ARM, ExecutionPath("eager", "fp32")),
    ],
)
def test_auto_path_follows_the_cpu_features(features, want):
    assert choose_path("cpu", "auto", features) == want
    cpu = torch.device("cpu")
    if int8_available():
        assert resolve_path("auto", "auto", cpu, features) == want
    # An explicit precision is that arithmetic, in eager: never int8.
    assert choose_path("cpu", "fp32", features) == ExecutionPath("eager", "fp32")
    assert resolve_path("auto", "bf16", cpu, features) == ExecutionPath("eager", "bf16")
    # An explicit backend with precision auto gets bf16 only where the CPU computes it.
    float_precision = "bf16" if features.native_bf16 else "fp32"
    assert resolve_path("compile", "auto", cpu, features) == ("compile", float_precision)
    assert resolve_path("reference", "fp32", cpu, features) == ("reference", "fp32")


def test_cuda_choice_ignores_the_cpu():
    assert choose_path("cuda", "auto", AVX2, cuda_bf16=True) == ExecutionPath("eager", "bf16")
    assert choose_path("cuda", "auto", XEON_AMX, cuda_bf16=False) == ("eager", "fp16")
    assert choose_path("cuda", "fp32", XEON_AMX) == ("eager", "fp32")
