#!/usr/bin/env python3
"""Where the detector's floor goes: what-if copies of its detections, refined from the truth.

The floor rows of docs/results-estimate.md refine the online detections from the true pose
(`robokeygen eval --oracle-floor`, the copy `experiments estimate` writes to
WORK/floor-CAM-online). This script edits that copy in chosen ways and measures the floor
again, so the table says which of the detector's errors cost the most AUC:

- near: keypoints within 10 px (per 640 px of width) of the truth, their error scaled;
- far: keypoints beyond 10 px dropped (confidence 0, so the fits' weight floor), or put
  back at the truth plus a near keypoint's error (error vector and confidence drawn from
  the same camera's near keypoints), for all keypoints or a named subset.

Usage: scripts/floor-whatif.py [--work-dir runs/det1000] [--bin target/release/robokeygen]
                               [--out docs/results-floor-whatif.md]
"""
import argparse, json, math, os, random, re, shutil, subprocess, sys, tempfile

CAMERAS = ["xbox62", "rs70", "azure93"]
FAR_PX = 10.0
PROXIMAL = {f"kp{i:02d}" for i in range(0, 9)}
DISTAL = {f"kp{i:02d}" for i in range(9, 14)}
TWINNED = {"kp07", "kp13"}

# (label, near scale, what happens to the far keypoints, which far keypoints)
VARIANTS = [
    ("as detected (the floor of docs/results-estimate.md)", 1.0, "keep", None),
    ("near errors halved", 0.5, "keep", None),
    ("near errors zero", 0.0, "keep", None),
    ("far keypoints dropped", 1.0, "drop", None),
    ("far kp07 and kp13 (the twinned) fixed", 1.0, "fix", TWINNED),
    ("far kp00-kp08 (up to the elbow) fixed", 1.0, "fix", PROXIMAL),
    ("far kp09-kp13 (forearm to flange) fixed", 1.0, "fix", DISTAL),
    ("all far keypoints fixed", 1.0, "fix", None),
    ("all far fixed and near halved", 0.5, "fix", None),
]


def frames(root):
    """(relative folder, file name) of every frame JSON under a DREAM folder."""
    for d, _, files in sorted(os.walk(root)):
        for f in sorted(files):
            if f.endswith(".json") and not f.startswith("_"):
                yield os.path.relpath(d, root), f


def width_of(truth, rel):
    with open(os.path.join(truth, rel, "_camera_settings.json")) as fh:
        return json.load(fh)["camera_settings"][0]["captured_image_size"]["width"]


def load_pairs(copy, truth):
    """Per frame: the copy's JSON, each keypoint's true projection keyed by name, and the
    frame's pixels per 640 px of width (read once per folder)."""
    out = []
    px_of = {}
    for rel, f in frames(copy):
        with open(os.path.join(copy, rel, f)) as fh:
            det = json.load(fh)
        with open(os.path.join(truth, rel, f)) as fh:
            gt = {k["name"]: k["projected_location"] for k in json.load(fh)["objects"][0]["keypoints"]}
        if rel not in px_of:
            px_of[rel] = width_of(truth, rel) / 640.0
        out.append((rel, f, det, gt, px_of[rel]))
    return out


def error(k, gt, px):
    g = gt[k["name"]]
    d = k["projected_location"]
    return [(d[0] - g[0]) / px, (d[1] - g[1]) / px]


def near_pool(pairs):
    """The error vectors (per 640 px) and confidences of a camera's near keypoints, from
    which a fixed far keypoint draws its own."""
    pool = []
    for _, _, det, gt, px in pairs:
        for k in det["objects"][0]["keypoints"]:
            if k["name"].startswith("kp"):
                e = error(k, gt, px)
                if math.hypot(*e) < FAR_PX:
                    pool.append((e, k.get("confidence", 1.0)))
    return pool


def write_variant(pairs, pool, copy, out, near, far, subset, rng):
    """A copy of the floor folder with its keypoints edited; names that alias a keypoint
    (panda_link0 beside kp00, ...) get the same edit, since they share its projection."""
    for d, _, files in os.walk(copy):
        rel = os.path.relpath(d, copy)
        os.makedirs(os.path.join(out, rel), exist_ok=True)
        for f in files:
            if f.startswith("_"):
                shutil.copy(os.path.join(d, f), os.path.join(out, rel, f))
    for rel, f, det, gt, px in pairs:
        det = json.loads(json.dumps(det))
        kps = det["objects"][0]["keypoints"]
        by_position = {}
        for k in kps:
            key = tuple(k["projected_location"])
            if key in by_position:  # an alias of a keypoint already edited
                k.update({n: v for n, v in by_position[key].items() if n != "name"})
                if "second_projected_location" not in by_position[key]:
                    k.pop("second_projected_location", None)
                continue
            e = error(k, gt, px)
            g = gt[k["name"]]
            if math.hypot(*e) < FAR_PX:
                k["projected_location"] = [g[0] + near * e[0] * px, g[1] + near * e[1] * px]
            elif far == "drop":
                k["confidence"] = 0.0
            elif far == "fix" and (subset is None or k["name"] in subset):
                (ex, ey), c = rng.choice(pool)
                k["projected_location"] = [g[0] + near * ex * px, g[1] + near * ey * px]
                k["confidence"] = c
                k.pop("second_projected_location", None)
            by_position[key] = k
        with open(os.path.join(out, rel, f), "w") as fh:
            json.dump(det, fh)


def floor_auc(binary, folder):
    res = subprocess.run([binary, "eval", "--oracle-floor", folder], capture_output=True, text=True)
    m = re.search(r"AUC@0\.1 m\s+([0-9.]+)", res.stdout + res.stderr)
    if res.returncode != 0 or not m:
        sys.exit(f"floor-whatif: `{binary} eval --oracle-floor {folder}` failed:\n{res.stderr}")
    return float(m.group(1))


def far_rates(pairs):
    """Per keypoint: the share of its detections beyond 10 px."""
    n, far = {}, {}
    for _, _, det, gt, px in pairs:
        for k in det["objects"][0]["keypoints"]:
            if k["name"].startswith("kp"):
                n[k["name"]] = n.get(k["name"], 0) + 1
                far[k["name"]] = far.get(k["name"], 0) + (math.hypot(*error(k, gt, px)) >= FAR_PX)
    return {k: 100.0 * far[k] / n[k] for k in sorted(n)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work-dir", default="runs/det1000")
    ap.add_argument("--bin", default="target/release/robokeygen")
    ap.add_argument("--out", default="docs/results-floor-whatif.md")
    a = ap.parse_args()
    table = {}
    rates = {}
    for cam in CAMERAS:
        copy = os.path.join(a.work_dir, f"floor-{cam}-online")
        truth = os.path.join(a.work_dir, f"test-{cam}")
        if not os.path.isdir(copy) or not os.path.isdir(truth):
            sys.exit(f"floor-whatif: {copy} or {truth} is missing: run `robokeygen experiments estimate --work-dir {a.work_dir}` (with the set options of docs/results-estimate.md) first")
        pairs = load_pairs(copy, truth)
        rates[cam] = far_rates(pairs)
        pool = near_pool(pairs)
        for label, near, far, subset in VARIANTS:
            with tempfile.TemporaryDirectory() as tmp:
                write_variant(pairs, pool, copy, tmp, near, far, subset, random.Random(5))
                table.setdefault(label, {})[cam] = floor_auc(a.bin, tmp)
            print(f"floor-whatif: {cam} {label}: {table[label][cam]:.2f}", file=sys.stderr)
    lines = [
        "# Where the detector's floor goes",
        "",
        "Written by `scripts/floor-whatif.py --work-dir " + a.work_dir + "` from the online detections that",
        "`robokeygen experiments estimate` refines from the truth for its floor rows",
        "(`" + a.work_dir + "/floor-CAM-online`, the shipped detector unless that command named other weights).",
        "Each row edits those detections and refines them from the truth again (`robokeygen eval --oracle-floor`).",
        f"\"Near\" keypoints are within {FAR_PX:g} px per 640 px of the truth, \"far\" ones beyond. A fixed far keypoint",
        "is put at the truth plus an error vector and confidence drawn from the same camera's near keypoints.",
        "",
        "## Floor AUC@0.1 under each edit",
        "",
        "| edit | " + " | ".join(CAMERAS) + " |",
        "|---|" + "---|" * len(CAMERAS),
    ]
    for label, *_ in VARIANTS:
        lines.append(f"| {label} | " + " | ".join(f"{table[label][c]:.2f}" for c in CAMERAS) + " |")
    lines += ["", "## Share of each keypoint's online detections that are far (%)", "",
              "| keypoint | " + " | ".join(CAMERAS) + " |", "|---|" + "---|" * len(CAMERAS)]
    for k in rates[CAMERAS[0]]:
        lines.append(f"| {k} | " + " | ".join(f"{rates[c][k]:.1f}" for c in CAMERAS) + " |")
    tmp = a.out + ".tmp"
    with open(tmp, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    os.replace(tmp, a.out)
    print(f"floor-whatif: wrote {a.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
