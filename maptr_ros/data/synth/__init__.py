"""Synthetic datasets in the nuScenes on-disk format: road worlds, rendered cameras, map truth.

Modules: ``network`` (roads and junctions), ``paint`` (dividers and markings), ``props``
(buildings, trees, people, vehicles), ``world`` (surfaces and the map truth), ``trajectory``
(the ego's drive), ``sensors`` (the rig), ``texture``/``lighting``/``render`` (images),
``lidar`` (the ray-cast LIDAR_TOP sweeps),
``mapexp``/``tables``/``truth``/``writer`` (files), ``preview`` (pictures with the GT).
"""

from maptr_ros.data.synth.config import LOCATIONS, SynthConfig
from maptr_ros.data.synth.truth import load_scene_truth
from maptr_ros.data.synth.world import World, WorldTruth, build_world
from maptr_ros.data.synth.writer import ScenePlan, generate_dataset, plan_scene, scene_name

__all__ = [
    "LOCATIONS",
    "ScenePlan",
    "SynthConfig",
    "World",
    "WorldTruth",
    "build_world",
    "generate_dataset",
    "load_scene_truth",
    "plan_scene",
    "scene_name",
]
