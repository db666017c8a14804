"""The network a checkpoint holds, checked once for every reader: the ``Predictor``,
training's resume and ``--init-weights``, ``maptr-convert --check`` and the release tool.

``maptr_ros.checkpoint`` reads the file; this module checks what it holds against this
package: a valid ``MapTRConfig`` (of the expected name, if one is asked for), the package's
class list, and weights that fit the config exactly. Every failure is a ``CheckpointError``
whose message names the file.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from maptr_ros.checkpoint import CheckpointError, load_checkpoint
from maptr_ros.classes import CLASS_NAMES
from maptr_ros.model.config import MapTRConfig
from maptr_ros.model.maptr import MapTR, build_model


def checkpoint_config(
    ckpt: Mapping[str, Any], path: str | Path, expected_name: str | None = None
) -> MapTRConfig:
    """The network config a checkpoint was written with.

    Args:
        ckpt: the checkpoint's contents (``maptr_ros.checkpoint.load_checkpoint``).
        path: the file it came from, for the messages.
        expected_name: if given, the config name the checkpoint must have been trained with.

    Raises:
        CheckpointError: the stored config is invalid, or its name is not ``expected_name``.
    """
    stored = dict(ckpt["config"])
    origin = ckpt.get("origin")
    if isinstance(origin, Mapping) and origin.get("official") and "resize_filter" not in stored:
        # Official weights were trained on the reference's bilinear resize, whenever
        # maptr-convert wrote them (before the field existed: its LEGACY value is ours).
        stored["resize_filter"] = "bilinear"
    try:
        config = MapTRConfig.from_dict(stored)
    except (TypeError, ValueError) as exc:
        msg = f"checkpoint {path} holds an invalid model config: {exc}"
        raise CheckpointError(msg) from None
    if expected_name is not None and config.name != expected_name:
        msg = f"checkpoint {path} was trained with config {config.name!r}, not {expected_name!r}"
        raise CheckpointError(msg)
    return config


def check_class_names(ckpt: Mapping[str, Any], path: str | Path) -> None:
    """CheckpointError unless the checkpoint predicts this package's classes, in its order."""
    if tuple(ckpt["class_names"]) != CLASS_NAMES:
        msg = (
            f"checkpoint {path} predicts classes {list(ckpt['class_names'])}"
            f", this package {list(CLASS_NAMES)}"
        )
        raise CheckpointError(msg)


def load_weights(model: MapTR, ckpt: Mapping[str, Any], path: str | Path) -> None:
    """Load a checkpoint's weights into ``model``, every tensor placed (strict).

    Raises:
        CheckpointError: a key is missing or unexpected, or a tensor has the wrong shape.
    """
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as exc:
        msg = (
            f"checkpoint {path}: weights do not fit config "
            f"{model.config.name!r}: {str(exc).splitlines()[0]}"
        )
        raise CheckpointError(msg) from None


def load_network(
    path: str | Path, expected_name: str | None = None
) -> tuple[MapTR, dict[str, Any]]:
    """The network of a checkpoint file (on the CPU, in training mode) and the file's
    contents, after every check of this module.

    Raises:
        CheckpointError: the file is missing, unreadable or not a maptr_ros checkpoint, or
            what it holds does not fit (see ``checkpoint_config``, ``check_class_names``,
            ``load_weights``).
    """
    ckpt = load_checkpoint(path)
    config = checkpoint_config(ckpt, path, expected_name)
    check_class_names(ckpt, path)
    model = build_model(config)
    load_weights(model, ckpt, path)
    return model, ckpt
