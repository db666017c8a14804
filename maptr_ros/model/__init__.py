"""The MapTR network and its configs (camera preprocessing is ``maptr_ros.camera``)."""

from maptr_ros.model.config import MapTRConfig, get_config
from maptr_ros.model.maptr import MapTR, build_model

__all__ = ["MapTR", "MapTRConfig", "build_model", "get_config"]
