"""The int8 backbone and neck: static post-training quantisation with PyTorch's FX graph
mode on the oneDNN engine (AMX-INT8 or VNNI kernels where the CPU has them, AVX2 ones
elsewhere).

``quantize_backbone_neck`` traces ResNet + FPN, fuses every Conv + BatchNorm (+ ReLU) and,
with oneDNN's backend config, the residual Add + ReLU into the convolution before it (an
int8 add alone requantises both inputs: fused, the backbone runs about 1.5x faster),
calibrates the activation ranges on real-looking frames (``observe_activations``: rendered
synthetic frames, ``maptr_ros.runtime.int8_calibration``, whose result the Predictor caches) and
converts to int8: per-channel
symmetric int8 weights, per-tensor uint8 activations (full 8-bit range on CPUs with int8
dot-product instructions; 7 bits without them, where the AVX2 kernels would saturate).
The output is dequantised to float32 image features, so the encoder and decoder run as in
every other path.

Accuracy on the converted official nano fixture: feature SQNR about 33 dB; the final points'
and logits' distance to the reference network, and the mAP of trained models, are in
``docs/speed.md``.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Mapping, Sequence

import torch
from torch import nn
from torch.ao.quantization import QConfig, QConfigMapping
from torch.ao.quantization.backend_config import get_onednn_backend_config
from torch.ao.quantization.observer import HistogramObserver, PerChannelMinMaxObserver
from torch.ao.quantization.quantize_fx import convert_fx, prepare_fx

from maptr_ros.model.maptr import MapTR
from maptr_ros.runtime.cpu_features import CpuFeatures

#: The quantised engine the int8 path packs its weights for and runs on.
ENGINE = "onednn"


class BackboneNeck(nn.Module):
    """ResNet then FPN: images ``(B * N_cam, 3, H, W)`` -> features ``(B * N_cam, C, Hf, Wf)``."""

    def __init__(self, network: MapTR) -> None:
        super().__init__()
        self.backbone, self.neck = network.backbone, network.neck

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """See the class docstring."""
        return self.neck(self.backbone(images))


def int8_available() -> bool:
    """True if this torch build has the oneDNN quantised engine."""
    return ENGINE in torch.backends.quantized.supported_engines


def use_int8_engine() -> None:
    """Select the engine the int8 modules were packed for (a process-wide setting)."""
    if torch.backends.quantized.engine != ENGINE:
        torch.backends.quantized.engine = ENGINE


def qconfig_for(features: CpuFeatures) -> QConfig:
    """Observers for ``features``: 8-bit activations with int8 dot products, else 7-bit."""
    activation = HistogramObserver.with_args(
        dtype=torch.quint8, reduce_range=not features.int8_dot
    )
    weight = PerChannelMinMaxObserver.with_args(
        dtype=torch.qint8, qscheme=torch.per_channel_symmetric
    )
    return QConfig(activation=activation, weight=weight)


def _prepared(network: MapTR, example: torch.Tensor, features: CpuFeatures) -> nn.Module:
    """The traced, fused float backbone + neck with activation observers (FX prepare)."""
    float_model = BackboneNeck(copy.deepcopy(network).cpu().float().eval()).eval()
    mapping = QConfigMapping().set_global(qconfig_for(features))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.ao's deprecation notices, once per call
        return prepare_fx(
            float_model, mapping, (example,), backend_config=get_onednn_backend_config()
        )


def _example_input(network: MapTR) -> torch.Tensor:
    """A zero image batch ``(N_cam, 3, H, W)`` of the network's padded input size."""
    config = network.config
    return torch.zeros(config.num_cameras, 3, *config.input_size)


def observe_activations(
    network: MapTR, frames: Sequence[torch.Tensor], features: CpuFeatures
) -> dict[str, torch.Tensor]:
    """The activation observers' state after ``frames``: what the int8 conversion needs of
    the calibration (plain tensors, so it can be cached and read back as data).

    Raises:
        RuntimeError: no oneDNN quantised engine in this torch build.
        ValueError: no calibration frames.
    """
    if not int8_available():
        msg = f"this torch build has no {ENGINE} quantised engine"
        raise RuntimeError(msg)
    if not frames:
        msg = "int8 quantisation needs at least one calibration frame"
        raise ValueError(msg)
    use_int8_engine()
    prepared = _prepared(network, frames[0].to("cpu", torch.float32), features)
    with torch.no_grad():
        for frame in frames:
            prepared(frame.to("cpu", torch.float32))
    return {k: v.clone() for k, v in prepared.state_dict().items() if OBSERVER in k}


#: The name part of every activation observer in a prepared FX graph.
OBSERVER = "activation_post_process"


def quantize_backbone_neck(
    network: MapTR,
    calibration: Sequence[torch.Tensor] | Mapping[str, torch.Tensor],
    features: CpuFeatures,
) -> nn.Module:
    """An int8 copy of ``network``'s backbone and neck.

    Args:
        network: the eval-mode network, BatchNorm not folded (the FX fusion folds it).
        calibration: calibration images, each ``(N_cam, 3, H, W)`` normalised and padded as
            the ``Predictor`` prepares them, or the observer state ``observe_activations``
            returned for such images (the same int8 network, without running them again).
        features: the CPU's features (``qconfig_for``); those of the calibration.

    Returns:
        A module ``(B * N_cam, 3, H, W)`` float -> ``(B * N_cam, C, Hf, Wf)`` float32.

    Raises:
        RuntimeError: no oneDNN quantised engine in this torch build.
        ValueError: no calibration frames, or an observer state of another network.
    """
    if isinstance(calibration, Mapping):
        observers = dict(calibration)
    else:
        observers = observe_activations(network, list(calibration), features)
    use_int8_engine()
    prepared = _prepared(network, _example_input(network), features)
    wanted = {k for k in prepared.state_dict() if OBSERVER in k}
    if set(observers) != wanted:
        msg = (
            f"the int8 observer state does not fit this network ({len(observers)} entries, "
            f"{len(wanted)} expected)"
        )
        raise ValueError(msg)
    try:
        prepared.load_state_dict(observers, strict=False)
    except RuntimeError as exc:
        msg = f"the int8 observer state does not fit this network: {exc}"
        raise ValueError(msg) from None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        quantized = convert_fx(prepared, backend_config=get_onednn_backend_config())
    return quantized.eval()
