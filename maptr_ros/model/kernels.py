"""The fused CPU kernels of the sampling stages, when they are built, and the switch between
them and the pure-PyTorch paths.

``scripts/setup_env.sh`` compiles ``csrc/sampling.cpp`` into ``maptr_ros.model._sampling_ext``
(``scripts/build_kernels.py``). Where it could not be built, or was built for another torch or
another version of the kernels, the network runs its PyTorch sampling, the oracle of the
kernels, and says so once (a ``logging`` warning on the first use).

The kernels run only where they can stand in for the PyTorch path: CPU tensors, no autograd
(they have no backward), and not while tracing, compiling or exporting to ONNX; the fused
bf16 self-attention (``csrc/attention.cpp``) also needs a CPU with AVX-512-BF16. They are off
when the environment variable ``MAPTR_KERNELS`` is ``0``, and inside ``pytorch_sampling()``
(the tests compare both paths, ``maptr-bench`` times both).
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
from collections.abc import Iterator
from types import ModuleType

import torch

#: The interface version the Python side expects (``kKernelVersion`` in ``sampling.cpp``).
KERNEL_VERSION = 3
#: The environment variable that turns the kernels off (``0``).
ENV_SWITCH = "MAPTR_KERNELS"
EXTENSION = "maptr_ros.model._sampling_ext"

_log = logging.getLogger(__name__)
_state: dict[str, object] = {"loaded": False, "module": None, "why": "", "warned": False}
_forced_off: list[bool] = []


def _load() -> None:
    _state["loaded"] = True
    try:
        module = importlib.import_module(EXTENSION)
    except ImportError as error:  # not built, or built against another torch
        _state["why"] = f"{EXTENSION} does not import ({error})"
        return
    version = getattr(module, "KERNEL_VERSION", None)
    if version != KERNEL_VERSION:
        _state["why"] = f"{EXTENSION} is version {version}, this code needs {KERNEL_VERSION}"
        return
    _state["module"] = module


def extension(warn: bool = True) -> ModuleType | None:
    """The compiled extension, or None (warned once, unless ``warn`` is False) if there is
    none usable."""
    if not _state["loaded"]:
        _load()
    module = _state["module"]
    if module is None and warn and not _state["warned"]:
        _state["warned"] = True
        _log.warning(
            "fused CPU kernels unavailable: %s; the PyTorch sampling runs instead "
            "(build them with scripts/setup_env.sh or python scripts/build_kernels.py)",
            _state["why"],
        )
    return module  # type: ignore[return-value]


def unavailable_reason() -> str:
    """Why ``extension()`` is None ("" when it is not)."""
    extension(warn=False)
    return str(_state["why"])


def enabled() -> bool:
    """Whether the kernels may run: not switched off by ``MAPTR_KERNELS=0`` or
    ``pytorch_sampling()``."""
    return not _forced_off and os.environ.get(ENV_SWITCH, "1") != "0"


@contextlib.contextmanager
def pytorch_sampling(active: bool = True) -> Iterator[None]:
    """Within the block the PyTorch sampling and attention run even where the kernels are
    built (a no-op when ``active`` is False)."""
    if not active:
        yield
        return
    _forced_off.append(True)
    try:
        yield
    finally:
        _forced_off.pop()


def kernels_for(*tensors: torch.Tensor) -> ModuleType | None:
    """The extension if it can replace the PyTorch sampling for these inputs, else None."""
    if not enabled() or any(t.device.type != "cpu" for t in tensors):
        return None
    if torch.is_grad_enabled() and any(t.requires_grad for t in tensors):
        return None
    if torch.jit.is_tracing() or torch.compiler.is_compiling() or torch.onnx.is_in_onnx_export():
        return None
    return extension()


#: Head sizes the fused attention takes: multiples of 16 channels, up to 128.
ATTENTION_HEAD_DIMS = range(16, 129, 16)


def attention_kernel(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, heads: int
) -> ModuleType | None:
    """The extension if its fused bf16 attention can replace ``scaled_dot_product_attention``
    for ``q (B, L, C)``, ``k, v (B, S, C)`` in ``heads`` heads (no mask, no dropout: the
    caller's part), else None: bf16 tensors, a head size in ``ATTENTION_HEAD_DIMS``, at least
    one key, and a CPU with AVX-512-BF16."""
    if any(t.dtype != torch.bfloat16 or t.dim() != 3 for t in (q, k, v)):
        return None
    if q.shape[2] % heads or q.shape[2] // heads not in ATTENTION_HEAD_DIMS or k.shape[1] == 0:
        return None
    ext = kernels_for(q, k, v)
    if ext is None:
        return None
    if "attention" not in _state:
        _state["attention"] = bool(ext.attention_supported())
    return ext if _state["attention"] else None
