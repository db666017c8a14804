"""Training: configuration, optimisation, distributed set-up, the run loop."""

from maptr_ros.training.config import TrainConfig

__all__ = ["TrainConfig"]
