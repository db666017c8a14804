"""Shared pytest set-up: an isolated ROS 2 graph for this test session.

Every test session gets its own ``ROS_DOMAIN_ID`` (claimed: no two suites running at once on
one machine share it) and discovery limited to this machine, set before anything initialises
rclpy so that subprocesses (nodes launched through their console scripts) join the same
isolated graph.
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from maptr_ros.ros.graph_isolation import isolate_graph

# A domain id no other suite on this machine holds (a lock file per id, held until exit).
isolate_graph(force=True)
# Camera images are large messages: Fast DDS's large-data transports (shared memory, TCP)
# deliver them without the losses and multi-second retransmissions of fragmented UDP on a
# loaded machine. Both ends of every test use it.
os.environ.setdefault("FASTDDS_BUILTIN_TRANSPORTS", "LARGE_DATA")
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
os.environ.setdefault("MPLBACKEND", "Agg")
# The int8 path's calibration cache: the session's own, not the user's ~/.cache.
os.environ["MAPTR_ROS_CACHE"] = tempfile.mkdtemp(prefix="maptr-test-cache-")

sys.path.insert(0, str(Path(__file__).parent))

from ros_harness import RosTestGraph  # noqa: E402


@pytest.fixture(scope="session")
def small_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained ``small`` model saved as a checkpoint (seeded: the same every run)."""
    import torch

    from maptr_ros.checkpoint import model_payload, save_checkpoint
    from maptr_ros.model import build_model, get_config

    torch.manual_seed(0)
    config = get_config("small")
    path = tmp_path_factory.mktemp("checkpoint") / "small.pt"
    save_checkpoint(path, model_payload(build_model(config), config))
    return path


@pytest.fixture(scope="session")
def ros_graph() -> Iterator[RosTestGraph]:
    """rclpy initialised once for the session, with a spinning helper node; shut down after."""
    graph = RosTestGraph.start()
    try:
        yield graph
    finally:
        graph.stop()
