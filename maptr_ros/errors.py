"""The one error base of maptr_ros: every error the package raises on bad input or a bad
file derives from ``MaptrError``, so a command line catches exactly these and turns them
into one line while a bug still shows its traceback."""

from __future__ import annotations


class MaptrError(Exception):
    """A problem with what the user gave (a file, a value, a folder), said in one line."""
