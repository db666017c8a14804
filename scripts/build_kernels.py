"""Builds the fused CPU kernels (``maptr_ros/model/csrc/sampling.cpp``) into the package, in
place, as ``maptr_ros/model/_sampling_ext*.so``: run by ``scripts/setup_env.sh`` so that
nothing is compiled at run time.

It uses the compiler that ``torch.utils.cpp_extension`` finds (``c++``/``g++``, with OpenMP)
and setuptools, no ninja. Exit status 0 when the extension was built and imports, 1 when not;
the network then runs its pure-PyTorch sampling (``maptr_ros.model.kernels``).

Usage: ``python scripts/build_kernels.py``
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CSRC = ROOT / "maptr_ros" / "model" / "csrc"
#: The extension's sources; ``sampling.cpp`` defines the module.
SOURCES = (CSRC / "sampling.cpp", CSRC / "attention.cpp")
NAME = "maptr_ros.model._sampling_ext"


def build() -> None:
    """Compiles and links the extension next to the package's sources."""
    from setuptools import setup
    from torch.utils.cpp_extension import BuildExtension, CppExtension

    extension = CppExtension(
        NAME,
        [str(source.relative_to(ROOT)) for source in SOURCES],
        extra_compile_args=["-O3", "-fopenmp"],
        extra_link_args=["-fopenmp"],
    )
    with tempfile.TemporaryDirectory() as build_temp:
        setup(
            name="maptr_ros_kernels",
            ext_modules=[extension],
            cmdclass={"build_ext": BuildExtension.with_options(use_ninja=False)},
            script_args=["-q", "build_ext", "--inplace", "--build-temp", build_temp],
        )


def main() -> int:
    import os

    os.chdir(ROOT)
    try:
        build()
    except (Exception, SystemExit) as error:  # a compiler error exits through distutils
        print(f"build_kernels: the fused CPU kernels were not built ({error})", file=sys.stderr)
        return 1
    sys.path.insert(0, str(ROOT))
    from maptr_ros.model import kernels

    if kernels.extension(warn=False) is None:
        print("build_kernels: built, but the extension does not load", file=sys.stderr)
        return 1
    print("build_kernels: fused CPU kernels built")
    return 0


if __name__ == "__main__":
    sys.exit(main())
