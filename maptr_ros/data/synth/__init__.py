"""Synthetic datasets in the nuScenes on-disk format: road worlds, rendered cameras, map truth."""

from maptr_ros.data.synth.config import LOCATIONS, SynthConfig
from maptr_ros.data.synth.truth import load_scene_truth
from maptr_ros.data.synth.world import WorldTruth, build_world
from maptr_ros.data.synth.writer import generate_dataset, scene_name

__all__ = [
    "LOCATIONS",
    "SynthConfig",
    "WorldTruth",
    "build_world",
    "generate_dataset",
    "load_scene_truth",
    "scene_name",
]
