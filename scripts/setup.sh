#!/usr/bin/env bash
# Set-up: a Vulkan driver (Mesa's lavapipe when no GPU driver is installed; the renderer
# and the WGSL kernels need one) and the release build.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! ls /usr/share/vulkan/icd.d/*.json >/dev/null 2>&1; then
  echo "setup: no Vulkan driver found; installing mesa-vulkan-drivers (lavapipe)"
  export DEBIAN_FRONTEND=noninteractive
  (apt-get update -qq && apt-get install -y -qq mesa-vulkan-drivers) || sudo sh -c 'apt-get update -qq && apt-get install -y -qq mesa-vulkan-drivers'
fi
cargo build --release
