"""The device and precision policy: what ``device="auto"`` and ``precision="auto"`` mean, and
the torch dtype of each precision name. Inference, training, the node and the tools all ask
here.

- ``auto`` device: CUDA when there is one (this process's local rank under ``torchrun``),
  else the CPU.
- ``auto`` precision: bf16 where the hardware computes it (CUDA with bf16, or a CPU with
  AVX-512-BF16 or AMX-BF16), fp16 on other CUDA devices, fp32 on other CPUs (emulated bf16
  is slower than fp32).

torch is imported by the functions that need it, so the command lines can read the names
(``PRECISIONS``) without loading it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from maptr_ros.runtime.cpu_features import CpuFeatures, detect_cpu_features

if TYPE_CHECKING:
    import torch

#: The explicit precisions, each an autocast dtype (fp32: none).
PRECISIONS: tuple[str, ...] = ("fp32", "bf16", "fp16")
#: The precisions a caller may ask for: ``auto`` and the explicit ones.
PRECISION_CHOICES: tuple[str, ...] = ("auto", *PRECISIONS)
_DTYPE_NAMES: dict[str, str | None] = {"fp32": None, "bf16": "bfloat16", "fp16": "float16"}


def precision_dtype(name: str) -> torch.dtype | None:
    """The autocast dtype of an explicit precision (None for fp32); ValueError otherwise."""
    import torch

    if name not in _DTYPE_NAMES:
        msg = f"precision must be one of {', '.join(PRECISIONS)}, got {name!r}"
        raise ValueError(msg)
    dtype_name = _DTYPE_NAMES[name]
    return None if dtype_name is None else getattr(torch, dtype_name)


def resolve_device(name: str | torch.device, local_rank: int | None = None) -> torch.device:
    """``auto``: CUDA if available, else the CPU; any other name as ``torch.device`` reads it.

    With ``local_rank`` (a ``torchrun`` process), ``auto`` and a bare ``cuda`` mean that
    process's CUDA device ``cuda:<local_rank>``.
    """
    import torch

    if str(name) == "auto":
        if not torch.cuda.is_available():
            return torch.device("cpu")
        return torch.device("cuda") if local_rank is None else torch.device("cuda", local_rank)
    device = torch.device(name)
    if local_rank is not None and device.type == "cuda" and device.index is None:
        device = torch.device("cuda", local_rank)
    return device


def cpu_supports_bf16() -> bool:
    """True if this CPU computes bf16 natively (AVX-512-BF16 or AMX), so bf16 autocast pays."""
    return detect_cpu_features().native_bf16


def cuda_supports_bf16(device: torch.device) -> bool:
    """True if ``device`` is a CUDA device that computes bf16."""
    import torch

    return device.type == "cuda" and torch.cuda.is_bf16_supported()


def auto_precision(
    device_type: str, features: CpuFeatures | None = None, cuda_bf16: bool | None = None
) -> str:
    """The precision ``precision="auto"`` means on a device (module docstring).

    Args:
        device_type: ``cpu`` or ``cuda``.
        features: the CPU's features (default: this machine's, ``cpu_supports_bf16``).
        cuda_bf16: whether the CUDA device computes bf16 (default: ask torch).
    """
    if device_type == "cuda":
        if cuda_bf16 is None:
            import torch

            cuda_bf16 = torch.cuda.is_bf16_supported()
        return "bf16" if cuda_bf16 else "fp16"
    native = features.native_bf16 if features is not None else cpu_supports_bf16()
    return "bf16" if native else "fp32"
