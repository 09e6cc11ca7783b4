#!/bin/sh
# Prepares, here (where cargo and the network are), what the device check needs on a lent
# GPU machine, which has neither: the device-profile binary, stripped, at target/release/robokeygen
# (copied there when CARGO_TARGET_DIR points elsewhere), and the Vulkan loader's .deb in
# .gl/ (amd64, fetched with apt-get download; .gl/ is git-ignored). Then prints what would
# travel (scripts/travel-size.sh). See docs/device-check.md for the call that follows.
#
#   scripts/device-prep.sh
set -eu
cd "$(dirname "$0")/.."
# the `device` profile (Cargo.toml): the release build with whole-program LTO in one
# codegen unit, stripped; it goes where the check expects the release binary
cargo build --profile device --bin robokeygen
built=${CARGO_TARGET_DIR:-target}/device/robokeygen
mkdir -p target/release
strip -o target/release/robokeygen.stripped "$built"
mv target/release/robokeygen.stripped target/release/robokeygen
if ! ls .gl/libvulkan1_*_amd64.deb > /dev/null 2>&1; then
    mkdir -p .gl /tmp/amd64/partial
    o='-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/amd64'
    # shellcheck disable=SC2086
    apt-get $o update > /dev/null
    # shellcheck disable=SC2086
    (cd .gl && apt-get $o download libvulkan1)
fi
ls -l target/release/robokeygen .gl/*.deb
scripts/travel-size.sh
