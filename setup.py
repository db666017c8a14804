"""ament_python package setup for maptr_ros."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "maptr_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*"]),
    package_data={PACKAGE: ["py.typed", "**/*.yaml", "model/_sampling_ext*.so"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/config/rigs", glob("config/rigs/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
        (f"share/{PACKAGE}/models", glob("models/*.pt") + glob("models/*.md")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="maptr_ros developers",
    maintainer_email="maptr-ros@example.com",
    description="Online vectorized HD-map construction (MapTR) from surround-view cameras.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "mapper = maptr_ros.ros.node:main",
            "maptr-gt = maptr_ros.data.cli:gt_main",
            "maptr-synth = maptr_ros.data.cli:synth_main",
            "maptr-train = maptr_ros.training.cli:main",
            "maptr-eval = maptr_ros.evaluation.cli:main",
            "maptr-compare = maptr_ros.evaluation.compare:main",
            "maptr-bag = maptr_ros.bag.cli:main",
            "maptr-bench = maptr_ros.bench.inference:main",
            "maptr-soak = maptr_ros.bench.soak:main",
            "maptr-export = maptr_ros.export:main",
            "maptr-convert = maptr_ros.convert_official:main",
        ],
    },
)
