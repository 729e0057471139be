#!/usr/bin/env bash
# Installs the Debian 12 packages hsdslam needs to build and test. Idempotent; run as root.
set -euo pipefail

PACKAGES=(
  build-essential cmake ninja-build pkg-config git
  libeigen3-dev
  libopencv-dev
  libceres-dev
  libtbb-dev
  libcli11-dev
  libembree-dev
  nlohmann-json3-dev
  libspdlog-dev libfmt-dev
  libnanoflann-dev
  libgtest-dev libgmock-dev
  libbenchmark-dev
  chromium  # the viewer's browser test (headless, WebGL through SwiftShader)
  libtorch-dev libonnx-dev  # train/: hsdslam train-depth and its ONNX export (optional in CMake)
)

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "setup: all ${#PACKAGES[@]} packages already installed"
  exit 0
fi

echo "setup: installing ${#missing[@]} packages: ${missing[*]}"
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -q
$SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
echo "setup: done"
