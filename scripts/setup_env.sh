#!/usr/bin/env bash
# Creates or updates .venv with everything maptr_ros needs: the ROS 2 Jazzy wheels, torch,
# the Python dependencies, maptr_msgs (built from source into the venv) and maptr_ros itself
# (editable), and the fused CPU kernels (C++, compiled into maptr_ros/model; where they cannot
# be built the set-up says so and maptr_ros runs its PyTorch sampling). Idempotent: when
# nothing it depends on has changed, it returns in a second.
#
# Variables:
#   MAPTR_TORCH_SPEC   pip requirement for torch (default: torch==2.13.0, the CPU build
#                      found on these machines). On a GPU machine use e.g.
#                      MAPTR_TORCH_SPEC="torch==2.13.0 --index-url https://download.pytorch.org/whl/cu128"
#   MAPTR_PYTHON       interpreter that creates the venv (default: python3.11 or python3)
#   MAPTR_VENV         venv location (default: <repo>/.venv)
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${MAPTR_VENV:-$root/.venv}"
torch_spec="${MAPTR_TORCH_SPEC:-torch==2.13.0}"
python="${MAPTR_PYTHON:-$(command -v python3.11 || command -v python3)}"
stamp="$venv/.maptr-setup-stamp"

inputs_digest() {
  {
    echo "$torch_spec"
    "$python" --version 2>&1
    cat "$root/requirements.txt" "$root/constraints.txt" "$root/setup.py" "$root/setup.cfg"
    cat "$root/maptr_msgs/CMakeLists.txt" "$root/maptr_msgs/package.xml" "$root"/maptr_msgs/msg/*.msg
    cat "$root"/maptr_msgs/cmake/*.cmake "$root"/venv_interfaces/tf2_msgs/{CMakeLists.txt,package.xml,msg/*.msg}
    cat "$root/scripts/build_kernels.py" "$root"/maptr_ros/model/csrc/*.cpp
  } | sha256sum | cut -d' ' -f1
}

digest="$(inputs_digest)"
# The kernels are built into this checkout (several checkouts may share one venv).
kernels_log="$root/build/kernels.log"
kernels_done() {
  compgen -G "$root/maptr_ros/model/_sampling_ext*.so" >/dev/null || [[ -f "$kernels_log" ]]
}
if [[ -x "$venv/bin/python" && -f "$stamp" && "$(cat "$stamp")" == "$digest" ]] && kernels_done; then
  echo "setup: .venv is up to date ($venv)"
  exit 0
fi

step() { printf '\n== setup: %s\n' "$*"; }

if ! command -v cmake >/dev/null 2>&1; then
  step "installing cmake (needed to build maptr_msgs)"
  if [[ $(id -u) -eq 0 ]]; then
    apt-get update -qq && apt-get install -y -qq cmake >/dev/null
  else
    echo "setup: cmake is missing; install it (e.g. sudo apt-get install cmake) and rerun" >&2
    exit 1
  fi
fi

if [[ ! -x "$venv/bin/python" ]]; then
  step "creating $venv with $("$python" --version 2>&1)"
  "$python" -m venv "$venv"
fi
# pip warns about every package missing from this machine's local indexes: keep it quiet
pip() {
  "$venv/bin/python" -m pip --disable-pip-version-check "$@" 2>&1 \
    | { grep -v -E "Location '.*' is ignored" || true; }
}

step "installing $torch_spec"
# shellcheck disable=SC2086  # the spec may carry pip options such as --index-url
pip install -q $torch_spec

step "installing Python and ROS 2 dependencies (requirements.txt, constraints.txt)"
pip install -q -r "$root/requirements.txt" -c "$root/constraints.txt"

# Builds an ament_cmake interface package from source and installs it into the venv.
build_interfaces() {
  local src="$1" name
  name="$(basename "$src")"
  local build="$venv/build/$name"
  rm -rf "$build"
  mkdir -p "$build"
  (
    export AMENT_PREFIX_PATH="$venv" CMAKE_PREFIX_PATH="$venv"
    cmake -S "$src" -B "$build" -DCMAKE_INSTALL_PREFIX="$venv" \
      -DPython3_EXECUTABLE="$venv/bin/python" -DBUILD_TESTING=OFF >"$build/configure.log" 2>&1 \
      || { tail -30 "$build/configure.log" >&2; exit 1; }
    cmake --build "$build" -j "$(nproc)" >"$build/build.log" 2>&1 \
      || { tail -30 "$build/build.log" >&2; exit 1; }
    cmake --install "$build" >"$build/install.log" 2>&1 \
      || { tail -30 "$build/install.log" >&2; exit 1; }
  )
}

# The PyPI wheels have no tf2_msgs (needed for /tf in bags): build the minimal stand-in.
if [[ -f "$venv/build/tf2_msgs/install.log" ]] \
  || ! AMENT_PREFIX_PATH="$venv" "$venv/bin/python" -c "import tf2_msgs.msg" 2>/dev/null; then
  step "building tf2_msgs (TFMessage) into the venv"
  build_interfaces "$root/venv_interfaces/tf2_msgs"
fi

step "building maptr_msgs into the venv"
build_interfaces "$root/maptr_msgs"

step "installing maptr_ros (editable)"
pip install -q --no-deps --no-build-isolation -e "$root"

step "building the fused CPU kernels (scripts/build_kernels.py)"
mkdir -p "$root/build"
rm -f "$root"/maptr_ros/model/_sampling_ext*.so
if "$venv/bin/python" "$root/scripts/build_kernels.py" >"$kernels_log" 2>&1; then
  rm -f "$kernels_log"
else
  echo "setup: the fused CPU kernels were not built (see $kernels_log);" \
    "maptr_ros runs its PyTorch sampling instead" >&2
fi

step "checking the install"
AMENT_PREFIX_PATH="$venv" "$venv/bin/python" -c \
  "import rclpy, rclpy.lifecycle, lifecycle_msgs.srv, torch, maptr_msgs.msg, tf2_msgs.msg, maptr_ros; print('rclpy, torch', torch.__version__, 'and the messages import')"

echo "$digest" >"$stamp"
echo "setup: done ($venv)"
