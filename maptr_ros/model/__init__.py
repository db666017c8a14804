"""The MapTR network and its configs."""

from maptr_ros.model.config import MapTRConfig, get_config
from maptr_ros.model.maptr import MapTR, build_model

__all__ = ["MapTR", "MapTRConfig", "build_model", "get_config"]
