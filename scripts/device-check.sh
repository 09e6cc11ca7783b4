#!/bin/sh
# Device check for the GPU path: builds, runs the GPU parity tests with
# ROBOKEYGEN_REQUIRE_GPU=1 (no adapter = failure), the kernel benches (matmul GFLOP/s,
# sampler frames/s at K = 10 for 1, 16 and 256 frames, shipped and paper sizes), when
# the CLI has it `robokeygen bench lift --backend gpu`, the renderer's throughput and
# `robokeygen bench detect --backend gpu`. Everything goes to the folder
# given as $1 (or $OUT): one log per step, device.txt, summary.txt with each step's status.
#
#   scripts/device-check.sh results/h100
#
# WGPU_BACKEND / WGPU_ADAPTER_NAME pick the adapter as everywhere else.
set -u
DIR=${1:-${OUT:-}}
if [ -z "$DIR" ]; then
    echo "usage: $0 OUTDIR   (or set OUT)" >&2
    exit 2
fi
mkdir -p "$DIR" || exit 2
cd "$(dirname "$0")/.." || exit 2
SUMMARY="$DIR/summary.txt"
: > "$SUMMARY"
FAILED=0

# step NAME CMD...: runs CMD with its output in $DIR/NAME.log, records the exit status.
step() {
    name=$1
    shift
    start=$(date +%s)
    "$@" > "$DIR/$name.log" 2>&1
    rc=$?
    echo "$name: rc=$rc $(( $(date +%s) - start ))s: $*" >> "$SUMMARY"
    [ $rc -eq 0 ] || FAILED=1
    return $rc
}

{
    date -u
    uname -a
    command -v nvidia-smi > /dev/null && nvidia-smi
    command -v vulkaninfo > /dev/null && vulkaninfo --summary
    echo "WGPU_BACKEND=${WGPU_BACKEND:-} WGPU_ADAPTER_NAME=${WGPU_ADAPTER_NAME:-}"
} > "$DIR/device.txt" 2>&1

step build cargo build --release --all-targets || { cat "$SUMMARY"; exit 1; }
step tests env ROBOKEYGEN_REQUIRE_GPU=1 cargo test --release --test gpu_shaders_validate --test gpu_kernels --test gpu_sampler --test gpu_angles --test gpu_lift -- --nocapture
step bench_kernels env ROBOKEYGEN_BENCH_FRAMES=1,16,256 cargo bench --bench kernels
step bench_kernels_paper env ROBOKEYGEN_BENCH_ARCH=paper ROBOKEYGEN_BENCH_FRAMES=1,16,256 cargo bench --bench kernels -- sampler
if ./target/release/robokeygen bench lift --help 2>/dev/null | grep -q -- '--backend'; then
    step bench_lift_gpu ./target/release/robokeygen bench lift --backend gpu
    step bench_lift_gpu_paper ./target/release/robokeygen bench lift --backend gpu --arch paper
    step bench_lift_cpu ./target/release/robokeygen bench lift --backend cpu
    # AUC parity of the backends on the lifting test sets (the CPU rows dominate the time)
    step backends ./target/release/robokeygen experiments backends --out "$DIR/results-gpu.md" --work-dir "$DIR/backends-work"
else
    echo "bench_lift_gpu: skipped: robokeygen bench lift has no --backend" >> "$SUMMARY"
fi
# the renderer's images/s at 640x480 with the full Panda (MSAA, one pass, culled) and the
# detector's speed
step render_throughput cargo test --release --test render throughput -- --ignored --nocapture
step bench_detect_gpu ./target/release/robokeygen bench detect --backend gpu
# the device line the benches printed, and criterion's throughput lines
grep -h "device:" "$DIR"/bench_kernels.log > "$DIR/device_used.txt" 2>/dev/null
grep -h -B2 "thrpt:" "$DIR"/bench_kernels*.log > "$DIR/throughput.txt" 2>/dev/null
cat "$SUMMARY"
exit $FAILED
