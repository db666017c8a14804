"""Which execution path ``backend="auto"`` runs: the fastest path that is accurate, from the
device and, on the CPU, from its matrix extensions (``maptr_ros.runtime.cpu_features``).

On the CPU, with the precision left to ``auto``:

- int8 dot products (AMX-INT8, AVX-512-VNNI or AVX-VNNI) and native bf16 (AMX-BF16 or
  AVX-512-BF16): the ``int8`` path (int8 backbone + neck) with bf16 encoder and decoder;
  int8 convolutions run several times faster than bf16 ones, the rest at bf16 rate;
- int8 dot products only: ``int8`` with the encoder and decoder in fp32;
- AVX2 without int8 dot products: ``int8`` too, the encoder and decoder in bf16 where the
  CPU computes it natively, else in fp32. The AVX2 int8 kernels sum pairs of products in
  16 bits, so the activations are quantised to 7 bits (``quantize.qconfig_for``), which
  keeps the sums clear of saturation: on a 2-core AVX2 EPYC the first shipped model scored
  the mAP of fp32, faster than eager fp32 with folded BatchNorm (the figures:
  ``docs/speed.md``);
- no x86 int8 kernels at all (no AVX2): ``eager`` in bf16 where native, else fp32 (folded
  BatchNorm, channels-last).

An explicit precision (``fp32``, ``bf16``) asks for that arithmetic: the eager path in it
(int8 is not fp32). On CUDA: eager in bf16 where the device has it, else fp16. The
accuracy of each path against fp32 is stated in ``maptr_ros.runtime.inference``. What
``precision="auto"`` means alone is ``maptr_ros.runtime.device_policy.auto_precision``.
"""

from __future__ import annotations

from typing import NamedTuple

from maptr_ros.runtime.cpu_features import CpuFeatures
from maptr_ros.runtime.device_policy import auto_precision


class ExecutionPath(NamedTuple):
    """A backend (``eager``, ``int8``, ``compile``, ``onnxruntime``) and the precision of
    its float stages (``fp32``, ``bf16``, ``fp16``)."""

    backend: str
    precision: str


def choose_path(
    device_type: str, precision: str, features: CpuFeatures, cuda_bf16: bool = False
) -> ExecutionPath:
    """The path of ``backend="auto"`` (table in the module docstring).

    Args:
        device_type: ``cpu`` or ``cuda``.
        precision: the requested precision, ``auto`` or an explicit one.
        features: the CPU's features (pass them explicitly to test a choice).
        cuda_bf16: whether the CUDA device computes bf16.
    """
    if precision != "auto":
        return ExecutionPath("eager", precision)
    float_precision = auto_precision(device_type, features, cuda_bf16)
    if device_type == "cpu" and features.int8_kernels:
        return ExecutionPath("int8", float_precision)
    return ExecutionPath("eager", float_precision)
