#!/usr/bin/env python3
"""How near and from which side the camera sees the arm, per DREAM folder: the 5/25/50/75/95 %
quantiles over frames of the distance from the camera to the keypoints' centroid (metres) and
of the base's distance over the hand's (panda_link0 / panda_hand, camera frame). Folders of
clips (seqNNNN/) are read one frame per clip (the first), up to --max frames, drawn with a
fixed seed.

  scripts/camera-geometry.py runs/real/panda_1_unique runs/det/train-world-sp-12k runs/det/train-near-6k
"""
import argparse
import glob
import json
import math
import os
import random
import sys


def frames_of(folder, most):
    files = sorted(glob.glob(os.path.join(folder, "seq*", "000000.json")))
    if not files:
        files = sorted(f for f in glob.glob(os.path.join(folder, "*.json")) if not os.path.basename(f).startswith("_"))
    if len(files) > most:
        files = random.Random(1).sample(files, most)
    return files


def quantiles(v):
    v = sorted(v)
    return [round(v[min(int(len(v) * p), len(v) - 1)], 2) for p in (0.05, 0.25, 0.5, 0.75, 0.95)]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--max", type=int, default=1500, help="frames read per folder at most")
    ap.add_argument("--base", default="panda_link0")
    ap.add_argument("--hand", default="panda_hand")
    a = ap.parse_args()
    for folder in a.folders:
        centre, ratio = [], []
        for f in frames_of(folder, a.max):
            try:
                kps = json.load(open(f))["objects"][0]["keypoints"]
                where = {k["name"]: k["location"] for k in kps}
                pts = [k["location"] for k in kps]
                c = [sum(p[i] for p in pts) / len(pts) for i in range(3)]
                norm = lambda p: math.sqrt(sum(x * x for x in p))
                centre.append(norm(c))
                ratio.append(norm(where[a.base]) / norm(where[a.hand]))
            except (KeyError, IndexError, ValueError, ZeroDivisionError) as e:
                print("%s: left out (%s: %s)" % (f, type(e).__name__, e), file=sys.stderr)
        if not centre:
            print("%s: no frame with keypoints %s and %s" % (folder, a.base, a.hand), file=sys.stderr)
            continue
        print("%s: %d frames; centroid distance m (5/25/50/75/95 %%) %s; %s / %s distance %s"
              % (folder, len(centre), quantiles(centre), a.base, a.hand, quantiles(ratio)))


if __name__ == "__main__":
    main()
