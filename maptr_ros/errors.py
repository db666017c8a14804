"""The one error base of maptr_ros: every error the package raises on bad input or a bad
file derives from ``MaptrError``, so a command line catches exactly these and turns them
into one line while a bug still shows its traceback.

Each package has its own subclass, next to the code that raises it (``CheckpointError``
in ``maptr_ros.checkpoint``, ``DatasetError`` in ``maptr_ros.data.nuscenes``, ``BagError``
in ``maptr_ros.bag.errors``, ...); several also derive from the built-in error they
replaced (``ValueError``, ``LookupError``) for callers that catch that.
"""

from __future__ import annotations

import sys

#: Exit status of a command line refusing its input (argparse's, for a bad argument).
USAGE_EXIT = 2


class MaptrError(Exception):
    """A problem with what the user gave (a file, a value, a folder), said in one line."""


def first_line(error: BaseException) -> str:
    """The first line of an error's message (the class name for an empty one)."""
    return (str(error).strip().splitlines() or [type(error).__name__])[0]


def error_line(prog: str, error: BaseException) -> str:
    """``<prog>: error: <first line of the message>`` (the class name for an empty one)."""
    return f"{prog}: error: {first_line(error)}"


def report_error(prog: str, error: BaseException, status: int = USAGE_EXIT) -> int:
    """Print ``error_line`` to stderr and return ``status``, for ``main`` to return."""
    print(error_line(prog, error), file=sys.stderr)
    return status
