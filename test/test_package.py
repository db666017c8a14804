"""The ROS package layout: package.xml, and a colcon build of the workspace layout."""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
COLCON = Path(sys.prefix) / "bin" / "colcon"


def test_package_xml_declares_the_ros_dependencies() -> None:
    root = ET.parse(REPO / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "maptr_ros"
    depends = {e.text for e in root.iter() if e.tag in {"depend", "exec_depend"}}
    needed = {"rclpy", "sensor_msgs", "geometry_msgs", "std_msgs", "visualization_msgs"}
    assert needed | {"diagnostic_msgs", "maptr_msgs"} <= depends
    assert root.find("export/build_type").text == "ament_python"
    msgs = ET.parse(REPO / "maptr_msgs" / "package.xml").getroot()
    assert msgs.find("export/build_type").text == "ament_cmake"
    assert msgs.findtext("member_of_group") == "rosidl_interface_packages"


@pytest.mark.skipif(not COLCON.exists(), reason="colcon is not installed in this environment")
def test_colcon_builds_both_packages(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    (src / "maptr_ros").symlink_to(REPO)
    env = dict(
        os.environ,
        AMENT_PREFIX_PATH=sys.prefix,
        CMAKE_PREFIX_PATH=sys.prefix,
        PATH=f"{Path(sys.prefix) / 'bin'}{os.pathsep}{os.environ['PATH']}",
    )
    # The README's command: colcon stops at a package's folder, so the nested interface
    # package is named as a second base path.
    command = [
        str(COLCON), "--log-base", str(tmp_path / "log"), "build",
        "--base-paths", "src", "src/maptr_ros/maptr_msgs",
        "--build-base", str(tmp_path / "build"), "--install-base", str(tmp_path / "install"),
        "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}", "-DBUILD_TESTING=OFF",
    ]  # fmt: skip
    result = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]

    install = tmp_path / "install"
    mapper = install / "maptr_ros" / "lib" / "maptr_ros" / "mapper"
    assert mapper.is_file() and os.access(mapper, os.X_OK)
    assert (install / "maptr_ros/share/ament_index/resource_index/packages/maptr_ros").exists()
    assert (install / "maptr_ros/share/maptr_ros/package.xml").exists()

    python_dir = f"python{sys.version_info.major}.{sys.version_info.minor}"
    site = install / "maptr_msgs" / "lib" / python_dir
    check = (
        "import maptr_msgs, maptr_msgs.msg as m; from rclpy.serialization import "
        "serialize_message as s, deserialize_message as d; e = m.MapElementArray(); "
        "e.elements = [m.MapElement(class_id=2)]; "
        "assert d(s(e), m.MapElementArray).elements[0].class_id == 2; print(maptr_msgs.__file__)"
    )
    run_env = dict(
        env,
        PYTHONPATH=str(site / "site-packages"),
        LD_LIBRARY_PATH=f"{install / 'maptr_msgs' / 'lib'}{os.pathsep}"
        + os.environ.get("LD_LIBRARY_PATH", ""),
        AMENT_PREFIX_PATH=f"{install / 'maptr_msgs'}{os.pathsep}{sys.prefix}",
    )
    imported = subprocess.run(
        [sys.executable, "-c", check], env=run_env, capture_output=True, text=True
    )
    assert imported.returncode == 0, imported.stderr[-3000:]
    assert imported.stdout.strip().startswith(str(install)), imported.stdout
