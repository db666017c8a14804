"""An isolated ROS 2 graph for a test suite, the demo or the bench: a domain id of its own.

``claim_domain_id`` picks a ``ROS_DOMAIN_ID`` that no other process on this machine that uses
it holds: each id is a lock file (``fcntl.flock``) in the temporary folder, held until this
process exits, so two test suites started at once (a CI run beside a developer's) never
share a graph. Discovery is limited to this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE``), so
processes on other machines do not matter. Child processes inherit the environment, and
with it the graph.
"""

from __future__ import annotations

import fcntl
import os
import random
import tempfile
from collections.abc import MutableMapping
from pathlib import Path
from typing import IO

from maptr_ros.errors import MaptrError

#: Domain ids whose UDP ports are clear of Linux's ephemeral range (ROS 2's guidance);
#: 0 is everyone's default.
SAFE_DOMAIN_IDS: tuple[int, ...] = (*range(1, 102), *range(215, 233))
#: The held lock files of this process (released when it exits).
_held: list[IO[bytes]] = []


class NoFreeDomainError(MaptrError, RuntimeError):
    """Every safe domain id is held by another process on this machine."""


def _lock_dir() -> Path:
    path = Path(tempfile.gettempdir()) / "maptr_ros_domains"
    path.mkdir(exist_ok=True)
    return path


def claim_domain_id(rng: random.Random | None = None) -> int:
    """A domain id no other claimant on this machine holds, held until this process exits."""
    ids = list(SAFE_DOMAIN_IDS)
    (rng or random.SystemRandom()).shuffle(ids)
    folder = _lock_dir()
    for domain_id in ids:
        handle = (folder / f"{domain_id}.lock").open("ab")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            continue
        _held.append(handle)
        return domain_id
    msg = f"all {len(ids)} safe ROS domain ids are held by other processes ({folder})"
    raise NoFreeDomainError(msg)


def isolate_graph(environ: MutableMapping[str, str] = os.environ, force: bool = False) -> int:
    """Put this process (and its children) on a claimed domain id, discovery on localhost.

    A domain id and discovery range already set in ``environ`` are kept (a user who wants to
    watch the demo in RViz sets both) unless ``force``: the test suite forces, since it must
    not join a graph a user's nodes run on. Returns the domain id.
    """
    if not force and environ.get("ROS_DOMAIN_ID"):
        domain_id = int(environ["ROS_DOMAIN_ID"])
    else:
        domain_id = claim_domain_id()
        environ["ROS_DOMAIN_ID"] = str(domain_id)
    if force or not environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE"):
        environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if force:
        environ.pop("ROS_LOCALHOST_ONLY", None)
    return domain_id
