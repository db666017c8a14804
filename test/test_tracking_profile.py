"""The published-tracks profile (``config/mapper_tracks.yaml``) on the shipped sample bag.

The profile file is what a user passes to the node; here it drives the node's own
parameter-to-tracker path over the network outputs recorded in the sample bag's golden
outputs, and the published tracks are held to issue #43's figures: frame-to-frame
consistency of at least 98 % and ids kept for at least 95 % of the elements seen again.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from maptr_ros.bag.recorded_rig import rig_from_bag
from maptr_ros.bench.tracking import frame_figures, read_frames, read_poses, retrack
from maptr_ros.ros.element_tracking import tracking_from_params
from maptr_ros.ros.node_params import PARAMETERS

REPO = Path(__file__).resolve().parents[1]
PROFILE = REPO / "config" / "mapper_tracks.yaml"
SAMPLE_BAG = REPO / "test" / "data" / "sample_scene"
GOLDEN = REPO / "test" / "data" / "sample_scene_golden"


def profile_params() -> dict:
    return yaml.safe_load(PROFILE.read_text())["mapper"]["ros__parameters"]


def test_profile_names_declared_parameters_with_valid_values() -> None:
    specs = {spec.name: spec for spec in PARAMETERS}
    for name, value in profile_params().items():
        assert name in specs, name
        spec = specs[name]
        assert type(value) is type(spec.default), name
        if spec.value_range is not None:
            low, high = spec.value_range
            assert low <= value <= high, name


def test_profile_reaches_the_consistency_and_id_targets_on_the_sample_bag() -> None:
    values = {spec.name: spec.default for spec in PARAMETERS} | profile_params()
    tracking = tracking_from_params(values.__getitem__, lookup=None)
    assert tracking is not None
    frames = read_frames(GOLDEN)
    poses = read_poses(SAMPLE_BAG, frames, "map", "base_link")
    assert len(frames) == 40 and all(p is not None for p in poses)
    T_base_from_bev = rig_from_bag(SAMPLE_BAG).T_base_from_bev
    raw = frame_figures(frames, poses, T_base_from_bev)
    published = retrack(frames, poses, tracking.tracker.params)
    tracked = frame_figures(published, poses, T_base_from_bev)
    assert tracked.consistency_pct >= 98.0, tracked.format()
    assert tracked.ids_kept_pct >= 95.0, tracked.format()
    assert tracked.consistency_pct > raw.consistency_pct
