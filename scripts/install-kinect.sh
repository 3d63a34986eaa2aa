#!/usr/bin/env bash
# Real Kinect v2: build libfreenect2 at a pinned commit into .venv/opt/libfreenect2 and our
# binding to it (drivers/_freenect2*.so, with that library's path baked in: no LD_LIBRARY_PATH).
# Usage: bash scripts/install-kinect.sh            (after scripts/install.sh)
#   LIBFREENECT2_SRC=path/to/libfreenect2-<commit>.tar.gz   build from a local archive (no internet)
#   LIBFREENECT2_GPU=1   also build the OpenGL/OpenCL/CUDA pipelines where their SDKs are installed
set -euo pipefail
cd "$(dirname "$0")/.."
COMMIT=fd64c5d9b214df6f6a55b4419357e51083f15d93  # master after v0.2.1: has Freenect2Replay
SHORT=${COMMIT:0:7}
PREFIX=$PWD/.venv/opt/libfreenect2
PY=.venv/bin/python
[ -x "$PY" ] || { echo "install-kinect: run scripts/install.sh first (no .venv)" >&2; exit 1; }

pkgs=(cmake pkg-config g++ libusb-1.0-0-dev libturbojpeg0-dev)
[ -n "${LIBFREENECT2_SRC:-}" ] || pkgs+=(git ca-certificates)
missing=()
for p in "${pkgs[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
if ((${#missing[@]})); then
    echo "install-kinect: system packages: ${missing[*]}"
    if [ "$(id -u)" -eq 0 ]; then SUDO=""; elif command -v sudo >/dev/null; then SUDO=sudo; else
        echo "install-kinect: need root or sudo to apt-get install ${missing[*]}" >&2; exit 1
    fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

# quiet steps: the log's tail is shown only when one fails
step() { local log=$1; shift; "$@" >"$log" 2>&1 || { tail -n 30 "$log" >&2; echo "install-kinect: failed: $* (log: $log)" >&2; exit 1; }; }

work=build/libfreenect2-$SHORT
if [ ! -f "$PREFIX/lib/cmake/freenect2/freenect2Config.cmake" ] || [ "$(cat "$PREFIX/COMMIT" 2>/dev/null)" != "$COMMIT" ]; then
    rm -rf "$work" && mkdir -p "$work"
    if [ -n "${LIBFREENECT2_SRC:-}" ]; then
        echo "install-kinect: libfreenect2 $SHORT from $LIBFREENECT2_SRC"
        tar xzf "$LIBFREENECT2_SRC" -C "$work" --strip-components=1
    else
        echo "install-kinect: libfreenect2 $SHORT from github.com/OpenKinect/libfreenect2"
        git clone -q https://github.com/OpenKinect/libfreenect2 "$work"
        git -C "$work" checkout -q "$COMMIT"
    fi
    gpu=OFF
    [ "${LIBFREENECT2_GPU:-0}" = 1 ] && gpu=ON
    step "$work/cmake.log" cmake -S "$work" -B "$work/build" -DCMAKE_BUILD_TYPE=Release -DCMAKE_INSTALL_PREFIX="$PREFIX" \
        -DENABLE_CXX11=ON -DENABLE_OPENGL=$gpu -DENABLE_OPENCL=$gpu -DENABLE_CUDA=$gpu \
        -DENABLE_VAAPI=OFF -DENABLE_TEGRAJPEG=OFF -DBUILD_EXAMPLES=OFF -DBUILD_OPENNI2_DRIVER=OFF
    step "$work/build.log" cmake --build "$work/build" -j"$(nproc)"
    step "$work/install.log" cmake --install "$work/build"
    # the replay's colour feed uses the JPEG processor's internal interface
    mkdir -p "$PREFIX/include/libfreenect2-internal/libfreenect2"
    cp "$work"/include/internal/libfreenect2/{rgb_packet_processor.h,packet_processor.h,allocator.h} \
        "$PREFIX/include/libfreenect2-internal/libfreenect2/"
    mkdir -p "$PREFIX/share/libfreenect2" && cp "$work/platform/linux/udev/90-kinect2.rules" "$PREFIX/share/libfreenect2/"
    echo "$COMMIT" >"$PREFIX/COMMIT"
fi

mkdir -p build
"$PY" -c 'import pybind11' 2>/dev/null || "$PY" -m pip install -q 'pybind11>=2.12,<4'
step build/_freenect2.cmake.log cmake -S drivers/_freenect2_src -B build/_freenect2 -DCMAKE_PREFIX_PATH="$PREFIX" \
    -Dpybind11_DIR="$("$PY" -m pybind11 --cmakedir)" -DPython_EXECUTABLE="$PWD/$PY"
step build/_freenect2.build.log cmake --build build/_freenect2 -j"$(nproc)"
"$PY" -c 'from tunnelbot.drivers import _freenect2 as m; print("install-kinect: binding to libfreenect2", m.LIBFREENECT2_VERSION, "pipelines:", ", ".join(m.available_pipelines()))'
echo "install-kinect: done. Kinect udev rule: sudo cp $PREFIX/share/libfreenect2/90-kinect2.rules /etc/udev/rules.d/"
