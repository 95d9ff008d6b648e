#!/usr/bin/env bash
# Installs the Debian packages flexblock needs to build and test, only when
# some are missing. Fast (a dpkg query) when everything is present.
#
#   Vulkan loader + lavapipe (CPU Vulkan), Khronos validation layer,
#   shaderc/glslang static libraries (linked by .cargo/config.toml), SPIR-V
#   tools, Xvfb for windowed tests, a TTF font for benchmark plots, pkg-config,
#   OpenMPI and libclang (the `mpi` feature: rsmpi's bindings are generated
#   by bindgen at build time).
set -euo pipefail

PACKAGES=(
  libvulkan1 mesa-vulkan-drivers vulkan-validationlayers vulkan-tools
  libshaderc-dev glslang-dev spirv-tools
  xvfb libxkbcommon-x11-0 fonts-dejavu-core
  pkg-config
  libopenmpi-dev openmpi-bin libclang-dev
)

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed'; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "setup: all ${#PACKAGES[@]} Debian packages present" >&2
  exit 0
fi

echo "setup: installing ${missing[*]}" >&2
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
echo "setup: done" >&2
