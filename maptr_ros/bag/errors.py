"""Errors of the bag tools."""

from __future__ import annotations

from maptr_ros.errors import MaptrError


class BagError(MaptrError):
    """A bag cannot be read or written; the message names the file and the problem."""
