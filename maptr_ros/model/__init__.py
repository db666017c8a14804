"""The MapTR network, its configs and its camera preprocessing.

``MapTR``, ``build_model``, ``MapTRConfig`` and ``get_config`` are loaded on first use, so
that importing a torch-free part of the package (``preprocess``, ``config``: what the data
tools, the evaluator's pictures and the bag tools need) does not import torch (several
seconds on a small machine).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from maptr_ros.model.config import MapTRConfig, get_config
    from maptr_ros.model.maptr import MapTR, build_model

__all__ = ["MapTR", "MapTRConfig", "build_model", "get_config"]


def __getattr__(name: str) -> object:
    """The package's names, from their modules on first use (PEP 562)."""
    if name in ("MapTR", "build_model"):
        from maptr_ros.model import maptr

        return getattr(maptr, name)
    if name in ("MapTRConfig", "get_config"):
        from maptr_ros.model import config

        return getattr(config, name)
    msg = f"module {__name__!r} has no attribute {name!r}"
    raise AttributeError(msg)
