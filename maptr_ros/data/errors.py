"""Errors of the data tools: a dataset that is missing, incomplete or asked for wrongly."""

from __future__ import annotations

from maptr_ros.errors import MaptrError


class DatasetError(MaptrError, ValueError):
    """A dataset is missing, incomplete, or a split is unknown."""


class DatasetFileError(DatasetError, FileNotFoundError):
    """A file of a dataset (a table, a map, an image) is missing or unreadable."""
