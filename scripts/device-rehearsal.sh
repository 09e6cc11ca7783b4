#!/bin/sh
# Rehearses the device check here, as a lent machine would run it: copies only what would
# travel (the files git tracks or would track, the stripped binary, .gl/) into a fresh
# folder, and runs scripts/device-check.sh --quick there with a clean environment whose
# PATH has no cargo or rustc. Run scripts/device-prep.sh first. Prints the check's report
# and the files it left in OUTDIR (default: a fresh temp folder); exits with its status.
#
#   scripts/device-rehearsal.sh [OUTDIR]
set -u
cd "$(dirname "$0")/.." || exit 2
for need in target/release/robokeygen .gl; do
    [ -e "$need" ] || { echo "no $need: run scripts/device-prep.sh first" >&2; exit 2; }
done
T=$(mktemp -d "${TMPDIR:-/tmp}/robokeygen-rehearsal.XXXXXX") || exit 2
OUTDIR=${1:-$T.out}
mkdir -p "$OUTDIR" || exit 2
git ls-files -z --cached --others --exclude-standard | tar --null -T - -cf - | tar -xf - -C "$T" || exit 2
mkdir -p "$T/target/release"
cp target/release/robokeygen "$T/target/release/" && cp -r .gl "$T/" || exit 2
echo "rehearsal folder $T: $(du -sm "$T" | cut -f1) MiB ($(find "$T" -type f | wc -l) files)"
CLEAN_PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
for tool in cargo rustc; do
    if PATH=$CLEAN_PATH command -v $tool > /dev/null; then
        echo "$tool is on $CLEAN_PATH: the rehearsal would not show that the check runs without it" >&2
        exit 2
    fi
done
start=$(date +%s)
env -i HOME="$T" PATH="$CLEAN_PATH" TMPDIR="${TMPDIR:-/tmp}" LANG=C.UTF-8 sh -c "cd '$T' && bash scripts/device-check.sh --quick '$OUTDIR'" > "$T.stdout" 2>&1
rc=$?
cat "$T.stdout"
echo
echo "device-check --quick: exit $rc in $(( $(date +%s) - start )) s; files in $OUTDIR:"
ls -l "$OUTDIR"
rm -rf "$T" "$T.stdout"
exit $rc
