"""Domain ids claimed per process, so that suites running at once never share a ROS graph."""

from __future__ import annotations

import subprocess
import sys

import pytest

from maptr_ros.ros import graph_isolation
from maptr_ros.ros.graph_isolation import NoFreeDomainError, claim_domain_id, isolate_graph


@pytest.fixture
def two_ids(tmp_path, monkeypatch):
    """Lock files in ``tmp_path`` and only the ids 7 and 8 to claim."""
    monkeypatch.setattr(graph_isolation.tempfile, "tempdir", str(tmp_path))
    monkeypatch.setattr(graph_isolation, "SAFE_DOMAIN_IDS", (7, 8))
    held = list(graph_isolation._held)
    yield tmp_path
    for handle in graph_isolation._held[len(held) :]:
        handle.close()  # closing releases the lock
    graph_isolation._held[:] = held


def test_each_claim_gets_an_id_nobody_else_holds(two_ids):
    first, second = claim_domain_id(), claim_domain_id()
    assert {first, second} == {7, 8}
    with pytest.raises(NoFreeDomainError, match="all 2 safe ROS domain ids are held"):
        claim_domain_id()


def test_another_process_cannot_claim_a_held_id(two_ids):
    held = claim_domain_id()
    script = (
        "import tempfile, sys\n"
        f"tempfile.tempdir = {str(two_ids)!r}\n"
        "from maptr_ros.ros import graph_isolation as g\n"
        "g.SAFE_DOMAIN_IDS = (7, 8)\n"
        "print(g.claim_domain_id(), g.claim_domain_id() if len(sys.argv) > 1 else '')\n"
    )
    other = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert other.returncode == 0, other.stderr
    assert int(other.stdout.split()[0]) == ({7, 8} - {held}).pop()
    exhausted = subprocess.run(
        [sys.executable, "-c", script, "twice"], capture_output=True, text=True
    )
    assert exhausted.returncode != 0 and "NoFreeDomainError" in exhausted.stderr


def test_isolate_graph_keeps_a_users_graph_unless_forced(two_ids):
    environ = {"ROS_DOMAIN_ID": "42", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
    assert isolate_graph(environ) == 42
    assert environ == {"ROS_DOMAIN_ID": "42", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
    forced = {**environ, "ROS_LOCALHOST_ONLY": "1"}
    domain_id = isolate_graph(forced, force=True)
    assert domain_id in (7, 8) and forced == {
        "ROS_DOMAIN_ID": str(domain_id),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
    }
    fresh: dict[str, str] = {}
    isolate_graph(fresh)
    assert fresh["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
