#!/bin/bash
# Device check for the GPU path, from the carried release binary alone: no cargo, no
# network. Runs `robokeygen selftest gpu` (every WGSL kernel against the CPU reference;
# exit 1 on any failure or without an adapter), the GPU benches (`bench lift` shipped and
# paper size, `bench detect`, `bench render`, `bench train` where the binary has it), the
# CPU lifting bench beside them, and `experiments backends` (AUC parity of the two backends
# on sampled test sets). Writes into OUTDIR (or $OUT): results-device.md (the device, each
# step's status, seconds and figures), device-check.log (every step's whole output),
# results-gpu.md (the backends' report). Three files: what a lent machine sends
# back is limited.
#
#   scripts/device-check.sh [--quick] [OUTDIR]
#
# Needs target/release/robokeygen (scripts/device-prep.sh builds and strips it) and a Vulkan
# loader: the system's, or the .deb files in .gl/, unpacked with dpkg -x into a private
# folder (never into /). Uses the NVIDIA ICD at /usr/local/nvidia/share/vulkan/icd.d when it
# is there. --quick runs the same steps at small sizes (the rehearsal on lavapipe). Every
# step is cut at what is left of 450 s, so the check ends within 8 minutes.
# WGPU_BACKEND / WGPU_ADAPTER_NAME pick the adapter as everywhere else.
set -u
QUICK=0
if [ "${1:-}" = "--quick" ]; then
    QUICK=1
    shift
fi
DIR=${1:-${OUT:-}}
if [ -z "$DIR" ]; then
    echo "usage: $0 [--quick] OUTDIR   (or set OUT)" >&2
    exit 2
fi
mkdir -p "$DIR" && DIR=$(cd "$DIR" && pwd) || exit 2
cd "$(dirname "$0")/.." || exit 2
ROOT=$(pwd)
BIN=$ROOT/target/release/robokeygen
LOG=$DIR/device-check.log
MD=$DIR/results-device.md
BUDGET_S=450
DEADLINE=$(( $(date +%s) + BUDGET_S ))
: > "$LOG"
say() { echo "$*" | tee -a "$LOG"; }

if [ ! -x "$BIN" ]; then
    say "no $BIN: run scripts/device-prep.sh where cargo is, and carry target/release/robokeygen"
    exit 2
fi
# the binary reads assets/ and weights/ from here, not from the folder it was built in
export ROBOKEYGEN_ROOT=$ROOT

# --- Vulkan: the carried loader, unpacked privately; the NVIDIA ICD where it is installed
WORK=$(mktemp -d "${TMPDIR:-/tmp}/robokeygen-device-check.XXXXXX") || exit 2
trap 'rm -rf "$WORK"' EXIT
LOADER="system"
if ls .gl/*.deb > /dev/null 2>&1; then
    for deb in .gl/*.deb; do
        dpkg -x "$deb" "$WORK/gl" || { say "dpkg -x $deb failed"; exit 2; }
    done
    libdirs=$(find "$WORK/gl" -name 'libvulkan.so*' -printf '%h\n' | sort -u | paste -sd:)
    if [ -z "$libdirs" ]; then
        say "the .deb files in .gl/ hold no libvulkan.so: fetch libvulkan1 (scripts/device-prep.sh)"
        exit 2
    fi
    export LD_LIBRARY_PATH=$libdirs${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}
    LOADER="carried ($(cd .gl && ls *.deb | paste -sd' '))"
fi
NVIDIA_ICD=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
if [ -f "$NVIDIA_ICD" ]; then
    export VK_DRIVER_FILES=$NVIDIA_ICD VK_ICD_FILENAMES=$NVIDIA_ICD
fi

# --- steps: step NAME CAP_S CMD...: CMD's output appended to the log (stdout also kept for
# the report), cut at CAP_S seconds or at the deadline, whichever is first
FAILED=0
ROWS=""
FIGURES=""
step() {
    local name=$1 cap=$2
    shift 2
    local left=$(( DEADLINE - $(date +%s) ))
    [ "$cap" -lt "$left" ] || cap=$left
    if [ "$cap" -lt 5 ]; then
        ROWS+="| $name | skipped: no time left of ${BUDGET_S} s | 0 |"$'\n'
        FAILED=1
        return 1
    fi
    {
        echo
        echo "=== $name: $* (at most ${cap} s)"
    } >> "$LOG"
    local start=$(date +%s) rc
    timeout -k 5 "$cap" "$@" > "$WORK/$name.out" 2> "$WORK/$name.err"
    rc=$?
    local secs=$(( $(date +%s) - start ))
    cat "$WORK/$name.out" >> "$LOG"
    grep -v 'XDG_RUNTIME_DIR' "$WORK/$name.err" | tr '\r' '\n' | grep -v '^\s*$' | tail -n 40 >> "$LOG"
    local status="ok"
    if [ $rc -eq 124 ] || [ $rc -eq 137 ]; then
        status="timed out at ${cap} s"
    elif [ $rc -ne 0 ]; then
        status="failed (exit $rc): $(grep -v 'XDG_RUNTIME_DIR' "$WORK/$name.err" | grep -i 'error' | tail -n 1 | cut -c1-200)"
    fi
    [ "$status" = "ok" ] || FAILED=1
    ROWS+="| $name | $status | $secs |"$'\n'
    # the command as run from the repository root, and its figures: stdout, or the report
    # a step writes instead (REPORT=FILE before the call)
    local shown=$* figures
    shown=${shown//$ROOT\//}
    figures=$(cat "${REPORT:-$WORK/$name.out}" 2>/dev/null | grep -v '^$')
    FIGURES+=$'\n'"### $name"$'\n\n'"\`$shown\`"$'\n\n'"\`\`\`"$'\n'"$figures"$'\n'"\`\`\`"$'\n'
    return $rc
}

{
    date -u
    uname -a
    command -v nvidia-smi > /dev/null && nvidia-smi -L
    echo "loader: $LOADER; LD_LIBRARY_PATH=${LD_LIBRARY_PATH:-}; VK_DRIVER_FILES=${VK_DRIVER_FILES:-}"
    echo "WGPU_BACKEND=${WGPU_BACKEND:-} WGPU_ADAPTER_NAME=${WGPU_ADAPTER_NAME:-}"
} >> "$LOG" 2>&1

if [ $QUICK -eq 1 ]; then
    SELFTEST=(--quick)
    LIFT=(--batches 1,16 --reps 1)
    PAPER=(--batches 1 --reps 1 --steps 5)
    DETECT=(--batches 1 --reps 1)
    RENDER=(--frames 4)
    BACKENDS=(--frames 2 --seq-len 2 --cameras azure93 --k 3 --steps 3)
else
    SELFTEST=()
    LIFT=(--batches 1,16,256 --reps 3)
    PAPER=(--batches 1,16,256 --reps 2)
    DETECT=(--batches 1,16,64 --reps 5)
    RENDER=(--frames 40)
    BACKENDS=(--frames 100)
fi

step selftest_gpu 120 "$BIN" selftest gpu "${SELFTEST[@]}"
DEVICE=$(grep -m1 '^adapter: ' "$WORK/selftest_gpu.out" 2>/dev/null | sed 's/^adapter: //')
step bench_lift_gpu 60 "$BIN" bench lift --backend gpu "${LIFT[@]}"
step bench_detect_gpu 45 "$BIN" bench detect --backend gpu "${DETECT[@]}"
step bench_render 45 "$BIN" bench render "${RENDER[@]}"
step bench_lift_gpu_paper 60 "$BIN" bench lift --backend gpu --arch paper "${PAPER[@]}"
step bench_lift_cpu 60 "$BIN" bench lift --backend cpu "${LIFT[@]}"
REPORT=$DIR/results-gpu.md step backends 180 "$BIN" experiments backends --out "$DIR/results-gpu.md" --work-dir "$WORK/backends" "${BACKENDS[@]}"
if "$BIN" bench train --help 2>/dev/null | grep -q -- '--backend'; then
    step bench_train_gpu 60 "$BIN" bench train --backend gpu
fi

{
    echo "# Device check"
    echo
    echo "Written by \`scripts/device-check.sh$([ $QUICK -eq 1 ] && echo ' --quick')\` on $(date -u '+%Y-%m-%d %H:%M UTC'); do not edit by hand."
    echo
    echo "- Device: ${DEVICE:-no adapter line (see device-check.log)}"
    command -v nvidia-smi > /dev/null && echo "- nvidia-smi: $(nvidia-smi -L 2>/dev/null | head -n 1)"
    echo "- CPU threads: $(nproc); Vulkan loader: $LOADER"
    echo "- Binary: $("$BIN" --version 2>/dev/null), $(stat -c %s "$BIN") bytes"
    echo "- Result: $([ $FAILED -eq 0 ] && echo 'every step ok' || echo 'FAILED (see the table)')"
    echo
    echo "| step | status | seconds |"
    echo "|---|---|---|"
    printf '%s' "$ROWS"
    printf '%s' "$FIGURES"
} > "$MD"
cat "$MD"
exit $FAILED
