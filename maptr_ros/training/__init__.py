"""Training: configuration, optimisation, distributed set-up, checkpoints, the run loop."""

from maptr_ros.training.checkpoint import CheckpointError, load_checkpoint
from maptr_ros.training.config import TrainConfig

__all__ = ["CheckpointError", "TrainConfig", "load_checkpoint"]
