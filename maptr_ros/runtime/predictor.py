"""``Predictor``: a checkpoint in, map elements in metres out. Used by every consumer
(the ROS node, the bag tools, the evaluation).

A camera set comes in as ``CameraView`` s keyed by camera name (the cameras that have an
image). Each image, of any resolution, is fitted into the network input, normalised and
zero-padded (bottom, right) to ``config.input_size`` by the network's one camera
preprocessing (``maptr_ros.camera.preprocess``), exactly as the dataset prepares training
images; its ``lidar2img`` follows from its calibrated size alone.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import torch

from maptr_ros.camera.preprocess import CameraView, camera_set_inputs
from maptr_ros.can_bus import CAN_BUS_SIZE
from maptr_ros.checkpoint import CheckpointError, checkpoint_sha256
from maptr_ros.elements import MapElement
from maptr_ros.errors import MaptrError
from maptr_ros.model.from_checkpoint import load_network, model_bev_frame, model_rig
from maptr_ros.model.postprocess import DEFAULT_TOP_K, postprocess
from maptr_ros.runtime.cpu_features import CpuFeatures, detect_cpu_features
from maptr_ros.runtime.device_policy import (
    PRECISION_CHOICES,
    PRECISIONS,
    auto_precision,
    cuda_supports_bf16,
    resolve_device,
)
from maptr_ros.runtime.execution_path import ExecutionPath, choose_path
from maptr_ros.runtime.inference import BACKENDS, InferenceModel
from maptr_ros.runtime.int8_calibration import (
    CALIBRATION_SEED,
    CalibrationFrames,
    int8_observers,
)
from maptr_ros.runtime.quantize import int8_available
from maptr_ros.runtime.stage_timer import StageTimer, stage

__all__ = ["CameraView", "CheckpointError", "Predictor", "PredictorError"]

#: File name of the model shipped in ``models/`` (the node's default checkpoint).
DEFAULT_CHECKPOINT_NAME = "maptr_default.pt"


def default_checkpoint() -> Path:
    """The shipped model: ``models/`` of the source tree, else the installed share folder."""
    source = Path(__file__).resolve().parents[2] / "models" / DEFAULT_CHECKPOINT_NAME
    if source.exists():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory

        share = Path(get_package_share_directory("maptr_ros")) / "models" / DEFAULT_CHECKPOINT_NAME
        if share.exists():
            return share
    except Exception:  # no ROS install: only the source tree can hold it
        pass
    return source


def resolve_path(
    backend: str,
    precision: str,
    device: torch.device,
    features: CpuFeatures | None = None,
    int8_calibrated: bool = True,
) -> ExecutionPath:
    """The backend and precision a ``Predictor`` runs.

    ``backend="auto"``: ``maptr_ros.runtime.execution_path.choose_path`` from the device and
    the CPU's features (``features``, default this machine's): int8 backbone and neck where
    the CPU has int8 kernels (VNNI, AMX-INT8 or AVX2) and the precision is left to ``auto``,
    else eager.
    ``precision="auto"`` with an explicit backend: bf16 on CUDA devices with bf16 and on
    CPUs that compute it natively (AVX-512-BF16 or AMX), fp16 on other CUDA devices, else
    fp32. Explicit values pass through unchanged. ``int8_calibrated=False`` (no
    calibration frames at hand) keeps ``auto`` off the int8 path.
    """
    features = features or detect_cpu_features()
    cuda_bf16 = cuda_supports_bf16(device)
    if backend == "auto":
        path = choose_path(device.type, precision, features, cuda_bf16)
        if path.backend == "int8" and not (int8_available() and int8_calibrated):
            path = ExecutionPath("eager", path.precision)
        return path
    if precision == "auto":
        precision = auto_precision(device.type, features, cuda_bf16)
    return ExecutionPath(backend, precision)


class PredictorError(MaptrError, ValueError):
    """Inputs that do not fit the predictor (camera count, image or matrix shapes)."""


class Predictor:
    """Runs a trained MapTR checkpoint on camera images.

    Args:
        checkpoint: path of a checkpoint written by ``maptr-train``.
        device: ``auto`` (CUDA if available), ``cpu``, ``cuda``, ``cuda:N``.
        precision: ``fp32``, ``bf16`` or ``fp16`` (CUDA only) autocast for the network's
            float stages, or ``auto`` (see ``resolve_path``).
        backend: ``eager``, ``int8`` (int8 backbone and neck, CPU; calibrated at start-up on
            rendered synthetic frames, a few seconds), ``compile`` (torch.compile),
            ``onnxruntime`` (CPU, fp32) or ``auto`` (the fastest accurate path for this
            device and CPU, see ``resolve_path``); ``reference`` runs the unmodified eager
            network (no BatchNorm folding, no channels-last), the baseline of the benchmark.
        config: if given, the config name the checkpoint must have been trained with.
        top_k: elements kept per sample before the score threshold (reference 50).
        cpu_features: the CPU features the ``auto`` choices follow (default: this
            machine's, ``maptr_ros.runtime.cpu_features.detect_cpu_features``).
        calibration_frames: the images the ``int8`` path calibrates on (the applications
            pass ``maptr_ros.data.calibration_frames.RENDERED_FRAMES``); without them
            ``auto`` does not choose ``int8`` and ``backend="int8"`` is refused.

    Raises:
        CheckpointError: the file is missing or unreadable, is not a maptr_ros checkpoint,
            was trained with another config than ``config``, or its weights do not fit its
            config.
        PredictorError: an unknown precision, or fp16 without CUDA.
    """

    def __init__(
        self,
        checkpoint: str | Path,
        device: str | torch.device = "auto",
        precision: str = "auto",
        config: str | None = None,
        top_k: int = DEFAULT_TOP_K,
        backend: str = "auto",
        cpu_features: CpuFeatures | None = None,
        calibration_frames: CalibrationFrames | None = None,
    ) -> None:
        self.device = resolve_device(device)
        cpu_features = cpu_features or detect_cpu_features()
        backend, precision = resolve_path(
            backend, precision, self.device, cpu_features, calibration_frames is not None
        )
        if backend not in (*BACKENDS, "reference"):
            choices = ", ".join(["auto", *BACKENDS, "reference"])
            msg = f"backend must be one of {choices}, got {backend!r}"
            raise PredictorError(msg)
        if backend in ("onnxruntime", "int8") and self.device.type != "cpu":
            msg = f"the {backend} backend runs on the CPU only"
            raise PredictorError(msg)
        if backend == "int8" and calibration_frames is None:
            msg = "the int8 backend calibrates on camera frames: pass calibration_frames"
            raise PredictorError(msg)
        if backend == "onnxruntime":
            precision = "fp32"
        if precision not in PRECISIONS:
            choices = ", ".join(PRECISION_CHOICES)
            msg = f"precision must be one of {choices}, got {precision!r}"
            raise PredictorError(msg)
        if precision == "fp16" and self.device.type != "cuda":
            msg = "fp16 inference needs a CUDA device; use fp32 or bf16 on the CPU"
            raise PredictorError(msg)
        self.precision = precision
        self.top_k = top_k
        self.checkpoint_path = Path(checkpoint)
        self.model, ckpt = load_network(self.checkpoint_path, config)
        self.config = self.model.config
        #: The pose of the network's BEV grid in ``base_link``, as the checkpoint records it
        #: (``maptr_ros.camera.bev_frame``; nuScenes' LIDAR_TOP for nuScenes models).
        self.bev_frame = model_bev_frame(ckpt, self.checkpoint_path)
        #: The rig the model was trained for (the nuScenes rig unless it records its own).
        self.rig = model_rig(ckpt, self.config, self.checkpoint_path)
        self.model.to(self.device).eval()
        self.backend = backend
        self._calibration_frames = calibration_frames
        calibration = None
        #: Where the int8 path's calibration came from (None for the other paths).
        self.int8_calibration: str | None = None
        if backend == "int8":
            found = int8_observers(
                self.model,
                self.checkpoint_sha256,
                cpu_features,
                calibration_frames,
            )
            calibration, self.int8_calibration = found.observers, found.source
        self.runner = InferenceModel(
            self.model,
            "eager" if backend == "reference" else backend,
            precision,
            self.device,
            optimize=backend != "reference",
            calibration=calibration,
            features=cpu_features,
        )
        self.step = int(ckpt.get("state", {}).get("step", 0))
        origin = ckpt.get("origin")
        #: Where the weights came from: ``{"official": name, "file", "sha256", ...}`` for a
        #: converted official checkpoint (``maptr-convert``), else None.
        self.origin: dict[str, Any] | None = dict(origin) if isinstance(origin, dict) else None

    @cached_property
    def checkpoint_sha256(self) -> str:
        """SHA-256 of the checkpoint file (read once: the int8 cache key and the model id)."""
        return checkpoint_sha256(self.checkpoint_path)

    @cached_property
    def model_id(self) -> str:
        """Config name and the first 8 hex digits of the checkpoint file's SHA-256, with
        ``official`` between them for weights converted from an official checkpoint
        (``nano-official-1a2b3c4d``)."""
        tag = "-official" if self.origin and self.origin.get("official") else ""
        return f"{self.config.name}{tag}-{self.checkpoint_sha256[:8]}"

    @property
    def uses_can_bus(self) -> bool:
        """True if the network takes the ego pose and motion (``can_bus``, see
        ``maptr_ros.can_bus``): the official nano and tiny do; without one, ``predict``
        uses ``fallback_can_bus()`` (at rest, heading 0)."""
        return self.config.use_can_bus

    @property
    def camera_names(self) -> tuple[str, ...]:
        """The cameras the network expects, in input order."""
        return self.config.camera_names

    def preprocess(
        self, views: Mapping[str, CameraView]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Network inputs of one camera set.

        Args:
            views: the cameras that have an image, by camera name (any subset of
                ``camera_names``); each image of any size, fitted into the network input
                (``maptr_ros.camera.preprocess.camera_set_inputs``).

        Returns:
            images ``(1, N_cam, 3, H, W)``, lidar2img ``(1, N_cam, 4, 4)``, camera_mask
            ``(1, N_cam)`` bool, on the predictor's device.

        Raises:
            PredictorError: no camera, a camera the model does not have, an image that is
                not ``(H, W, 3)`` uint8, or matrices of the wrong shape.
        """
        unknown = [name for name in views if name not in self.camera_names]
        if unknown:
            msg = (
                f"cameras {', '.join(unknown)} are not cameras of the model "
                f"({', '.join(self.camera_names)})"
            )
            raise PredictorError(msg)
        if not views:
            msg = "no camera image given: at least one camera is needed"
            raise PredictorError(msg)
        checked = {name: _checked_view(name, view) for name, view in views.items()}
        images, lidar2img, mask = camera_set_inputs(
            checked,
            self.camera_names,
            self.config.input_size,
            self.config.pixel_mean,
            self.config.pixel_std,
            self.config.resize_filter,
        )
        return (
            torch.from_numpy(images)[None].to(self.device),
            torch.from_numpy(lidar2img)[None].to(self.device),
            torch.from_numpy(mask)[None].to(self.device),
        )

    def calibration_frames(self, count: int = 4) -> list[torch.Tensor]:
        """Network input images ``(N_cam, 3, H, W)`` of ``count`` frames of the predictor's
        calibration source, prepared as ``preprocess`` prepares camera images: what the
        ``int8`` path calibrates on. PredictorError without a source."""
        if self._calibration_frames is None:
            msg = "this predictor was made without calibration_frames"
            raise PredictorError(msg)
        return self._calibration_frames(self.config, count, CALIBRATION_SEED)

    @torch.inference_mode()
    def forward(
        self,
        images: torch.Tensor,
        lidar2img: torch.Tensor,
        camera_mask: torch.Tensor | None,
        can_bus: torch.Tensor | None = None,
        timer: StageTimer | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw network outputs ``(L, B, N, C)`` logits and ``(L, B, N, P, 2)`` points;
        ``can_bus (B, 18)`` or None (see ``uses_can_bus``); ``timer`` times the stages."""
        if camera_mask is None:
            camera_mask = torch.ones(images.shape[:2], dtype=torch.bool, device=images.device)
        return self.runner(images, lidar2img, camera_mask, can_bus, timer)

    def predict(
        self,
        views: Mapping[str, CameraView],
        score_threshold: float = 0.0,
        can_bus: np.ndarray | None = None,
        timer: StageTimer | None = None,
    ) -> list[MapElement]:
        """Map elements (metres, BEV frame, descending score) of one camera set.

        ``views`` as in ``preprocess``; elements scoring under ``score_threshold`` are
        dropped. ``can_bus`` is the ``(18,)`` ego pose and motion of the set
        (``maptr_ros.can_bus``), used by networks that take it (``uses_can_bus``). ``timer``
        times the stages of this call (``preprocess``, the network's three, ``postprocess``).
        """
        with stage(timer, "preprocess"):
            inputs = self.preprocess(views)
            can_bus_input = self._can_bus_tensor(can_bus)
        cls_logits, pts = self.forward(*inputs, can_bus_input, timer)
        with stage(timer, "postprocess"):
            return postprocess(
                cls_logits, pts, self.config.pc_range, self.top_k, score_threshold=score_threshold
            )[0]

    def _can_bus_tensor(self, can_bus: np.ndarray | None) -> torch.Tensor | None:
        if can_bus is None or not self.uses_can_bus:
            return None
        arr = np.asarray(can_bus, dtype=np.float32).reshape(-1)
        if arr.shape != (CAN_BUS_SIZE,) or not np.isfinite(arr).all():
            msg = f"can_bus must be {CAN_BUS_SIZE} finite numbers, got shape {arr.shape}"
            raise PredictorError(msg)
        return torch.from_numpy(arr)[None].to(self.device)

    def predict_batch(
        self, batch: dict[str, Any], score_threshold: float = 0.0
    ) -> list[list[MapElement]]:
        """Map elements per sample of a batch from ``maptr_ros.data.dataset.collate`` (its
        ``can_bus (B, 18)`` is used where present)."""
        images = batch["images"].to(self.device)
        if images.shape[1] != self.config.num_cameras:
            msg = f"batch has {images.shape[1]} cameras, the model {self.config.num_cameras}"
            raise PredictorError(msg)
        lidar2img = batch["lidar2img"].to(self.device)
        camera_mask = batch.get("camera_mask")
        if camera_mask is not None:
            camera_mask = camera_mask.to(self.device)
        can_bus = batch.get("can_bus") if self.uses_can_bus else None
        if can_bus is not None:
            can_bus = can_bus.to(self.device)
        cls_logits, pts = self.forward(images, lidar2img, camera_mask, can_bus)
        return postprocess(
            cls_logits, pts, self.config.pc_range, self.top_k, score_threshold=score_threshold
        )


def _checked_view(name: str, view: CameraView) -> CameraView:
    """The view with float64 matrices; PredictorError for a bad image or matrix."""
    image = np.asarray(view.image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        msg = f"{name}: expected an (H, W, 3) uint8 RGB image, got {image.shape} {image.dtype}"
        raise PredictorError(msg)
    return CameraView(
        image,
        _matrix(view.intrinsics, (3, 3), f"{name} intrinsics"),
        _matrix(view.T_camera_from_bev, (4, 4), f"{name} T_camera_from_bev"),
        view.camera_size,
    )


def _matrix(value: np.ndarray, shape: tuple[int, int], what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        msg = f"{what}: expected shape {shape}, got {arr.shape}"
        raise PredictorError(msg)
    return arr
