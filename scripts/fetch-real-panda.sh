#!/usr/bin/env bash
# Builds the real Franka Panda development set (DREAM folder) from a public-repository snapshot.
#
# Source: GitHub repository tristinxie/panda_dataset (MIT licence), commit
# 8c443122572b1d6e9b268749cdafde88e813dc25, folder panda_dataset/panda_1 (275 steps of 320x240
# PNG frames, 47 distinct captures, joint angles, one camera-to-base calibration). Later commits
# removed the folder; it exists only in that commit's history. Get a bare mirror of that
# repository (any clone works: git clone --bare), then:
#
#   scripts/fetch-real-panda.sh /path/to/panda_dataset.git [OUT] [--unique]
#
# OUT defaults to runs/real/panda_1 in this checkout (git-ignored); --unique keeps one step
# per distinct capture (the source saves each capture about six times: 47 captures in 275
# steps), the development set of `robokeygen experiments real`:
#
#   scripts/fetch-real-panda.sh GIT_DIR runs/real/panda_1_unique --unique
#
# Needs the release build (scripts/setup.sh) for its last step, `robokeygen label`.
set -euo pipefail
if [ $# -lt 1 ]; then
  echo "usage: $0 GIT_DIR [OUT] [--unique]" >&2
  exit 2
fi
root=$(cd "$(dirname "$0")/.." && pwd)
git_dir=$1; shift
out=$root/runs/real/panda_1
if [ $# -ge 1 ] && [ "${1#--}" = "$1" ]; then out=$1; shift; fi
python3 "$root/scripts/real-panda-dataset.py" --git-dir "$git_dir" --out "$out" \
  --commit 8c443122572b1d6e9b268749cdafde88e813dc25 --folder panda_dataset/panda_1 "$@"
# the ground-truth keypoints, by forward kinematics from each frame's joints and the pose,
# and each frame's arm mask drawn at them (the segmentation stage's truth)
"$root/target/release/robokeygen" label --masks "$out"
