"""Execution paths of a trained MapTR for inference: eager fp32 (the reference) and the
optimised paths the ``Predictor`` and ``maptr-bench`` use.

The network runs as three stages, so that every path can be timed per stage inside one call
(``maptr_ros.runtime.stage_timer``): ``features`` (backbone + neck), ``bev`` (GKT encoder) and
``decode`` (map decoder).

Paths (``backend``) and their accuracy against eager fp32 (final points, normalised BEV
units where 1.0 spans the map; ``test/test_inference.py`` and ``test/test_official.py``
check them):

- ``eager``: PyTorch eager. With ``optimize=True``: BatchNorm folded into the convolutions,
  channels-last convolutions, the chosen autocast precision, and under bf16 / fp16 the
  convolution and linear weights cast once ahead of time (autocast would cast them on every
  call; the arithmetic is the same). fp32: within 1e-4; bf16: within 2e-2.
- ``int8``: the backbone and neck quantised to int8 (``maptr_ros.runtime.quantize``, oneDNN
  engine: AMX-INT8 or VNNI), calibrated on ``calibration`` frames; encoder and decoder as
  ``eager`` in the chosen precision (the features cast to it once). CPU only. int8 + fp32:
  within 5e-3; int8 + bf16: 2e-2.
- ``compile``: the optimised eager stages through ``torch.compile`` (Inductor), one compiled
  callable per stage with static shapes; the encoder's inputs are made alike for every call
  (``can_bus`` always given, as a dense tensor, outside the compiled graph), so that calling
  stages alone or timing them inside whole calls, in any order, never recompiles. The first
  call compiles (tens of seconds on a small CPU).
- ``onnxruntime``: each stage exported to ONNX and run by ONNX Runtime (CPU, fp32).

The decoder's self-attention in bf16 on a CPU with AVX-512-BF16 runs the fused kernel of
``maptr_ros.model.kernels`` (elsewhere ``scaled_dot_product_attention``, on the CPU its flash
kernel); the deformable attention and GKT sample through the fused kernels where they are
built (else ``grid_sample`` and a dense matmul). Under ``int8`` + bf16 the quantised features
leave in bf16, so that the encoder and decoder stay in bf16 between their linears.
"""

from __future__ import annotations

import contextlib
import copy
import tempfile
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from maptr_ros.can_bus import fallback_can_bus
from maptr_ros.model.backbone import BasicBlock, Bottleneck, ResNet
from maptr_ros.model.example_inputs import example_inputs
from maptr_ros.model.maptr import MapTR
from maptr_ros.runtime.cpu_features import CpuFeatures, detect_cpu_features
from maptr_ros.runtime.device_policy import precision_dtype
from maptr_ros.runtime.quantize import quantize_backbone_neck, use_int8_engine
from maptr_ros.runtime.stage_timer import StageTimer, stage

BACKENDS: tuple[str, ...] = ("eager", "int8", "compile", "onnxruntime")
#: Stage names, as ``maptr-bench`` and the ``StageTimer`` report them.
STAGE_NAMES: dict[str, str] = {
    "features": "backbone+neck",
    "bev": "encoder",
    "decode": "decoder",
}


def fold_batchnorm(model: MapTR) -> MapTR:
    """A copy of ``model`` (eval mode) with every backbone BatchNorm folded into its conv.

    The folded network computes the same function as the eval-mode original (to float
    rounding) with one convolution instead of a convolution and a normalisation per layer.
    """
    folded = copy.deepcopy(model).eval()
    _fold_resnet(folded.backbone)
    return folded


def _fold_resnet(resnet: ResNet) -> None:
    resnet.conv1 = fuse_conv_bn_eval(resnet.conv1, resnet.bn1)
    resnet.bn1 = nn.Identity()
    for block in resnet.modules():
        if isinstance(block, BasicBlock | Bottleneck):
            for i in (1, 2, 3):
                conv, bn = getattr(block, f"conv{i}", None), getattr(block, f"bn{i}", None)
                if conv is not None and isinstance(bn, nn.BatchNorm2d):
                    setattr(block, f"conv{i}", fuse_conv_bn_eval(conv, bn))
                    setattr(block, f"bn{i}", nn.Identity())
            down = block.downsample
            if isinstance(down, nn.Sequential) and isinstance(down[1], nn.BatchNorm2d):
                block.downsample = nn.Sequential(fuse_conv_bn_eval(down[0], down[1]))


def cast_matmul_weights(module: nn.Module, dtype: torch.dtype) -> None:
    """Cast the weights and biases of every ``Linear`` and ``Conv2d`` in ``module`` to
    ``dtype`` in place (memory format kept).

    Under autocast to ``dtype`` these layers cast their weights on every call; cast once,
    they compute the same products without the copies. Everything else (norms, embeddings,
    buffers) stays float32. Only for modules that run under that autocast.
    """
    for layer in module.modules():
        if isinstance(layer, nn.Linear | nn.Conv2d):
            for param in layer.parameters(recurse=False):
                param.data = param.data.to(dtype)


class _Features(nn.Module):
    """Stage 1: images ``(B, N_cam, 3, H, W)`` -> features ``(B, N_cam, C, H/32, W/32)``."""

    def __init__(self, model: MapTR) -> None:
        super().__init__()
        self.model = model

    def forward(self, images: torch.Tensor, camera_mask: torch.Tensor) -> torch.Tensor:
        keep = camera_mask.bool()[:, :, None, None, None]
        images = torch.where(keep, images, torch.zeros_like(images))
        return self.model.extract_features(images)


class _Int8Features(nn.Module):
    """Stage 1 of the ``int8`` path: the quantised backbone + neck, float32 in; out in
    ``dtype``, the precision of the stages after it (None: float32).

    Under bf16 the features leave in bf16: the encoder keeps its BEV queries in the
    features' dtype, so float32 features would run the whole encoder and decoder residual
    stream in float32, every bf16 linear casting its input and its output back (the
    ``copy_`` at the top of the int8-bf16 profile).
    """

    def __init__(self, quantized: nn.Module, dtype: torch.dtype | None = None) -> None:
        super().__init__()
        self.quantized = quantized
        self.dtype = dtype

    def forward(self, images: torch.Tensor, camera_mask: torch.Tensor) -> torch.Tensor:
        b, n_cam = images.shape[:2]
        keep = camera_mask.bool()[:, :, None, None, None]
        images = torch.where(keep, images, torch.zeros_like(images)).float()
        x = images.flatten(0, 1).contiguous(memory_format=torch.channels_last)
        use_int8_engine()
        feats = self.quantized(x)  # (B * N_cam, C, Hf, Wf) float32
        if self.dtype is not None:
            feats = feats.to(self.dtype)
        return feats.reshape(b, n_cam, *feats.shape[1:])


class _Encoder(nn.Module):
    """Stage 2: features, ``lidar2img (B, N_cam, 4, 4)``, mask, optional ``can_bus (B, 18)``
    -> BEV ``(B, C, bev_h, bev_w)``."""

    def __init__(self, model: MapTR, image_size: tuple[int, int]) -> None:
        super().__init__()
        self.model = model
        self.image_size = image_size

    def forward(
        self,
        features: torch.Tensor,
        lidar2img: torch.Tensor,
        camera_mask: torch.Tensor,
        can_bus: torch.Tensor | None = None,
    ) -> torch.Tensor:
        can_bus = self.model.can_bus_input(can_bus, features.shape[0])
        return self.model.encoder(features, lidar2img, self.image_size, camera_mask, can_bus)


class InferenceModel:
    """A MapTR network prepared for one execution path.

    Args:
        model: the trained network (not modified).
        backend: ``eager``, ``int8``, ``compile`` or ``onnxruntime``.
        precision: ``fp32``, ``bf16`` or ``fp16`` autocast of the float stages
            (``onnxruntime`` runs fp32).
        device: where the network runs (``int8`` and ``onnxruntime``: CPU only).
        optimize: fold BatchNorm, channels-last, weights cast once (``eager``); the other
            backends always start from the optimised network.
        calibration: ``int8`` only: calibration images, each ``(N_cam, 3, H, W)`` as the
            ``Predictor`` prepares them, or their observer state
            (``maptr_ros.runtime.quantize.observe_activations``).
        features: ``int8`` only: the CPU features the quantisation is set up for (default:
            this machine's).

    Call it like ``MapTR.forward`` (``camera_mask`` required; ``timer`` times the stages of
    the call); ``stages`` gives the three stage callables.
    """

    def __init__(
        self,
        model: MapTR,
        backend: str = "eager",
        precision: str = "fp32",
        device: str | torch.device = "cpu",
        optimize: bool = True,
        calibration: Sequence[torch.Tensor] | Mapping[str, torch.Tensor] | None = None,
        features: CpuFeatures | None = None,
    ) -> None:
        if backend not in BACKENDS:
            msg = f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}"
            raise ValueError(msg)
        precision_dtype(precision)  # ValueError for an unknown precision
        self.device = torch.device(device)
        if backend in ("onnxruntime", "int8") and self.device.type != "cpu":
            msg = f"the {backend} backend runs on the CPU only"
            raise ValueError(msg)
        if backend == "int8" and not calibration:
            msg = "the int8 backend needs calibration frames"
            raise ValueError(msg)
        if backend == "onnxruntime":
            precision = "fp32"
        self.backend, self.precision, self.config = backend, precision, model.config
        optimize = optimize or backend != "eager"
        # The reference path runs the caller's network itself: no second copy of the weights.
        net = fold_batchnorm(model) if optimize else model.eval()
        net = net.to(self.device)
        if optimize and backend != "onnxruntime":
            net = net.to(memory_format=torch.channels_last)
            dtype = precision_dtype(precision)
            if dtype is not None:
                cast_matmul_weights(net, dtype)
        self.network = net
        image_size = tuple(model.config.input_size)
        features_stage: nn.Module = _Features(net)
        if backend == "int8":
            if not isinstance(calibration, Mapping):
                calibration = list(calibration or ())
            quantized = quantize_backbone_neck(
                model, calibration, features or detect_cpu_features()
            )
            features_stage = _Int8Features(quantized, precision_dtype(precision))
            del net.backbone, net.neck  # the float copies are not used
        modules = {
            "features": features_stage.eval(),
            "bev": _Encoder(net, image_size).eval(),
            "decode": net.decoder.eval(),
        }
        if backend == "onnxruntime":
            stages = _onnxruntime_stages(modules, self.config)
        else:
            stages = {
                name: self._wrap(m, autocast=not (backend == "int8" and name == "features"))
                for name, m in modules.items()
            }
        self._stages = {**stages, "bev": self._with_can_bus(stages["bev"])}

    def _autocast(self) -> contextlib.AbstractContextManager:
        dtype = precision_dtype(self.precision)
        if dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=dtype)

    def _wrap(self, module: nn.Module, autocast: bool = True) -> Callable[..., torch.Tensor]:
        fn = torch.compile(module, dynamic=False) if self.backend == "compile" else module

        def run(*args: torch.Tensor) -> torch.Tensor:
            precision = self._autocast() if autocast else contextlib.nullcontext()
            with torch.inference_mode(), precision:
                return fn(*args)

        return run

    def _with_can_bus(self, bev: Callable[..., torch.Tensor]) -> Callable[..., torch.Tensor]:
        """The encoder stage with its ``can_bus`` input made alike for every call: the
        network's own input (None, or the fallback where none is given) as a dense tensor,
        so that calls with and without one run the same compiled graph."""

        def run(
            features: torch.Tensor,
            lidar2img: torch.Tensor,
            camera_mask: torch.Tensor,
            can_bus: torch.Tensor | None = None,
        ) -> torch.Tensor:
            can_bus = self.network.can_bus_input(can_bus, features.shape[0])
            if can_bus is None:
                return bev(features, lidar2img, camera_mask)
            return bev(features, lidar2img, camera_mask, can_bus.contiguous())

        return run

    @property
    def stages(self) -> dict[str, Callable[..., torch.Tensor]]:
        """``features(images, mask)``, ``bev(features, lidar2img, mask[, can_bus])``,
        ``decode(bev)``."""
        return self._stages

    def __call__(
        self,
        images: torch.Tensor,
        lidar2img: torch.Tensor,
        camera_mask: torch.Tensor,
        can_bus: torch.Tensor | None = None,
        timer: StageTimer | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(cls_logits (L, B, N, K), pts (L, B, N, Nv, 2))`` in float32, as ``MapTR``;
        with ``timer``, each stage timed as ``STAGE_NAMES`` names it."""
        stages = self._stages
        with stage(timer, STAGE_NAMES["features"]):
            features = stages["features"](images, camera_mask)
        with stage(timer, STAGE_NAMES["bev"]):
            bev = stages["bev"](features, lidar2img, camera_mask, can_bus)
        with stage(timer, STAGE_NAMES["decode"]):
            cls_logits, pts = stages["decode"](bev)
            cls_logits, pts = cls_logits.float(), pts.float()
        return cls_logits, pts


def _onnxruntime_stages(
    modules: dict[str, nn.Module], config
) -> dict[str, Callable[..., torch.Tensor]]:
    """Export each stage to ONNX (in a temporary folder) and wrap an ORT session per stage."""
    import onnxruntime as ort

    images, lidar2img = example_inputs(config, 1)
    mask = torch.ones(1, config.num_cameras, dtype=torch.bool)
    with torch.no_grad():
        features = modules["features"](images, mask)
        bev = modules["bev"](features, lidar2img, mask)
    bev_args: tuple[torch.Tensor, ...] = (features, lidar2img, mask)
    bev_inputs: tuple[str, ...] = ("features", "lidar2img", "camera_mask")
    if config.use_can_bus:
        bev_args += (torch.from_numpy(fallback_can_bus()).float()[None],)
        bev_inputs += ("can_bus",)
    examples = {
        "features": ((images, mask), ("images", "camera_mask"), ("features",)),
        "bev": (bev_args, bev_inputs, ("bev",)),
        "decode": ((bev,), ("bev",), ("cls_logits", "pts")),
    }
    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.log_severity_level = 3
    stages = {}
    with tempfile.TemporaryDirectory(prefix="maptr-ort-") as tmp:
        for name, (args, inputs, outputs) in examples.items():
            path = Path(tmp) / f"{name}.onnx"
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                torch.onnx.export(
                    modules[name],
                    args,
                    str(path),
                    dynamo=False,
                    opset_version=17,
                    input_names=list(inputs),
                    output_names=list(outputs),
                )
            session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
            stages[name] = _ort_runner(session, inputs, len(outputs))
    return stages


def _ort_runner(session, inputs: tuple[str, ...], n_out: int) -> Callable[..., torch.Tensor]:
    def run(*args: torch.Tensor):
        feed = {name: arg.detach().cpu().numpy() for name, arg in zip(inputs, args, strict=True)}
        out = [torch.from_numpy(o) for o in session.run(None, feed)]
        return out[0] if n_out == 1 else tuple(out)

    return run
