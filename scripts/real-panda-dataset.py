#!/usr/bin/env python3
"""Convert tristinxie/panda_dataset (real Franka Panda frames) into a DREAM folder.

Usage:
  python3 scripts/real-panda-dataset.py --git-dir /path/to/mirror.git --out runs/real/panda_1 \
      [--commit 8c443122572b1d6e9b268749cdafde88e813dc25] [--folder panda_dataset/panda_1]

Reads straight from the git objects (`git --git-dir DIR show COMMIT:PATH`); needs no work tree.
Python 3 standard library only.

Source layout (`<folder>/info.json`):
  calibration_info.intrinsic  3x3 K, pixels
  calibration_info.extrinsic  [[rx, ry, rz, tx, ty, tz]]: "cTr", the robot base in the camera
                              frame: Rodrigues vector (rad) then translation (metres);
                              X_cam = R(r) X_base + t
  steps{<unix time>: {img_file, joint_angles[7]}}  radians, panda_joint1..7 in order

Output (DREAM spelling, metres, OpenCV camera axes):
  _camera_settings.json, NNNNNN.json + NNNNNN.png per frame (in timestamp order), SOURCE.md,
  joints.csv (every step's time and joint angles: `robokeygen calibrate/adapt --joints FILE`).
  objects[0].quaternion_xyzw is DREAM's Unreal convention: R_cam_base = R(q) * R_UE,
  R_UE = [[0,-1,0],[0,0,-1],[1,0,0]], so q = quat(R_cam_base * R_UE^T).
  objects[0].keypoints is left empty (filled later from the joints and the pose by FK).
"""

import argparse
import datetime
import json
import math
import os
import re
import struct
import subprocess
import sys

DEFAULT_COMMIT = "8c443122572b1d6e9b268749cdafde88e813dc25"
DEFAULT_FOLDER = "panda_dataset/panda_1"
REPO = "tristinxie/panda_dataset"
JOINT_NAMES = ["panda_joint%d" % i for i in range(1, 8)]
# URDF limits (rad), used only to check that joint_angles really are radians.
JOINT_LIMITS = [(-2.8973, 2.8973), (-1.7628, 1.7628), (-2.8973, 2.8973), (-3.0718, -0.0698),
                (-2.8973, 2.8973), (-0.0175, 3.7525), (-2.8973, 2.8973)]
R_UE = [[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]


class InputError(Exception):
    pass


# ---------------------------------------------------------------- git access

def git_show(git_dir, commit, path):
    try:
        p = subprocess.run(["git", "--git-dir", git_dir, "show", "%s:%s" % (commit, path)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    except OSError as e:
        raise InputError("cannot run git: %s" % e)
    if p.returncode != 0:
        raise InputError("%s:%s: cannot read from %s: %s"
                         % (commit, path, git_dir, p.stderr.decode(errors="replace").strip()))
    return p.stdout


def git_resolve(git_dir, commit):
    p = subprocess.run(["git", "--git-dir", git_dir, "rev-parse", "--verify", commit + "^{commit}"],
                       stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    if p.returncode != 0:
        raise InputError("%s: commit %s not found: %s"
                         % (git_dir, commit, p.stderr.decode(errors="replace").strip()))
    return p.stdout.decode().strip()


# ---------------------------------------------------------------- small linear algebra

def matmul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def transpose(a):
    return [[a[j][i] for j in range(3)] for i in range(3)]


def matvec(a, v):
    return [sum(a[i][k] * v[k] for k in range(3)) for i in range(3)]


def rodrigues(r):
    """R = I + sin(th) K + (1 - cos(th)) K^2, th = |r|, K = [r/th]_x (OpenCV's cv2.Rodrigues)."""
    th = math.sqrt(sum(x * x for x in r))
    if th < 1e-12:
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    kx, ky, kz = (x / th for x in r)
    K = [[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]]
    K2 = matmul(K, K)
    s, c = math.sin(th), 1.0 - math.cos(th)
    return [[(1.0 if i == j else 0.0) + s * K[i][j] + c * K2[i][j] for j in range(3)] for i in range(3)]


def quat_xyzw(m):
    """Unit quaternion [x, y, z, w] of a rotation matrix (Shepperd), w >= 0."""
    tr = m[0][0] + m[1][1] + m[2][2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s
    elif m[0][0] > m[1][1] and m[0][0] > m[2][2]:
        s = math.sqrt(1.0 + m[0][0] - m[1][1] - m[2][2]) * 2
        w, x, y, z = (m[2][1] - m[1][2]) / s, 0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s
    elif m[1][1] > m[2][2]:
        s = math.sqrt(1.0 + m[1][1] - m[0][0] - m[2][2]) * 2
        w, x, y, z = (m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s
    else:
        s = math.sqrt(1.0 + m[2][2] - m[0][0] - m[1][1]) * 2
        w, x, y, z = (m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s
    n = math.sqrt(x * x + y * y + z * z + w * w)
    q = [x / n, y / n, z / n, w / n]
    return [-v for v in q] if q[3] < 0 else q


def quat_to_mat(q):
    x, y, z, w = q
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]


# ---------------------------------------------------------------- input checks

def is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def need(cond, where, what, got):
    if not cond:
        raise InputError("%s: %s: expected %s, got %s" % (where[0], where[1], what, json.dumps(got)[:200]))


def png_size(data, where):
    if data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        return None
    return struct.unpack(">II", data[16:24])


def jpeg_size(data):
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            i += 1
            continue
        marker = data[i + 1]
        if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF):
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return w, h
        seg = struct.unpack(">H", data[i + 2:i + 4])[0]
        i += 2 + seg
    return None


def image_info(data, path):
    s = png_size(data, path)
    if s:
        return "png", s
    s = jpeg_size(data)
    if s:
        return "jpg", s
    raise InputError("%s: not a PNG or JPEG image (first bytes %r)" % (path, data[:8]))


# ---------------------------------------------------------------- conversion

def load_info(git_dir, commit, folder):
    path = folder + "/info.json"
    raw = git_show(git_dir, commit, path)
    try:
        info = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise InputError("%s: not valid JSON: %s" % (path, e))
    need(isinstance(info, dict), (path, "(top level)"), "an object", type(info).__name__)
    cal = info.get("calibration_info")
    need(isinstance(cal, dict), (path, "calibration_info"), "an object", cal)

    K = cal.get("intrinsic")
    need(isinstance(K, list) and len(K) == 3 and all(isinstance(r, list) and len(r) == 3 and all(is_num(x) for x in r) for r in K),
         (path, "calibration_info.intrinsic"), "a 3x3 array of numbers", K)
    need(K[0][1] == 0 and K[1][0] == 0 and K[2] == [0, 0, 1] and K[0][0] > 0 and K[1][1] > 0,
         (path, "calibration_info.intrinsic"), "[[fx,0,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0", K)

    ex = cal.get("extrinsic")
    if isinstance(ex, list) and len(ex) == 1 and isinstance(ex[0], list):
        ex = ex[0]
    need(isinstance(ex, list) and len(ex) == 6 and all(is_num(x) for x in ex),
         (path, "calibration_info.extrinsic"), "[[rx, ry, rz, tx, ty, tz]] (6 numbers)", cal.get("extrinsic"))
    need(ex[5] > 0 and math.sqrt(sum(x * x for x in ex[3:])) < 20,
         (path, "calibration_info.extrinsic[3:6]"), "a translation in metres with the base in front of the camera (tz > 0, |t| < 20 m)", ex[3:])

    steps = info.get("steps")
    need(isinstance(steps, dict) and steps, (path, "steps"), "a non-empty object {timestamp: step}", type(steps).__name__)
    frames = []
    for ts, st in steps.items():
        at = "steps[%s]" % json.dumps(ts)
        try:
            t = float(ts)
        except ValueError:
            raise InputError("%s: %s: key is not a unix timestamp" % (path, at))
        need(isinstance(st, dict), (path, at), "an object", st)
        img = st.get("img_file")
        need(isinstance(img, str) and img and "/" not in img, (path, at + ".img_file"), "a file name", img)
        ja = st.get("joint_angles")
        need(isinstance(ja, list) and len(ja) == 7 and all(is_num(x) for x in ja),
             (path, at + ".joint_angles"), "7 numbers (radians)", ja)
        frames.append((t, ts, img, [float(x) for x in ja]))
    return info, K, ex, frames


def convert(args):
    git_dir, folder = args.git_dir, args.folder.rstrip("/")
    commit = git_resolve(git_dir, args.commit)
    info, K, ex, frames = load_info(git_dir, commit, folder)
    src_info = folder + "/info.json"

    # Time order: sort by the step key (unix seconds). The f<N> index in img_file is checked
    # against it.
    frames.sort(key=lambda f: f[0])
    ts_sorted = [f[0] for f in frames]
    if len(set(ts_sorted)) != len(ts_sorted):
        raise InputError("%s: steps: two steps have the same timestamp" % src_info)
    order_note = "sorted by the `steps` key (unix seconds)"
    idx = []
    for f in frames:
        stem = os.path.splitext(f[2])[0]
        tail = stem.rsplit("_f", 1)
        idx.append(int(tail[1]) if len(tail) == 2 and tail[1].isdigit() else None)
    if None not in idx and idx == sorted(idx):
        order_note += "; the f<N> index of img_file increases with it (f%d..f%d)" % (idx[0], idx[-1])
    elif None not in idx:
        print("warning: img_file f<N> indices are not in timestamp order; using timestamp order", file=sys.stderr)
        order_note += "; NOTE: the f<N> index of img_file does NOT follow it"
    json_order = [float(k) for k in info["steps"].keys()]
    if json_order == ts_sorted:
        order_note += "; info.json lists the steps in the same order"

    # Calibration: cTr, base in the camera frame.
    rvec, t = ex[:3], ex[3:]
    R_cam_base = rodrigues(rvec)
    q = quat_xyzw(matmul(R_cam_base, transpose(R_UE)))
    back = matmul(quat_to_mat(q), R_UE)
    err = max(abs(back[i][j] - R_cam_base[i][j]) for i in range(3) for j in range(3))
    assert err < 1e-9, err
    R_base_cam = transpose(R_cam_base)
    cam_in_base = [-v for v in matvec(R_base_cam, t)]
    q_cam_world = quat_xyzw(R_base_cam)

    fx, fy, cx, cy = K[0][0], K[1][1], K[0][2], K[1][2]

    # Joint units: radians if within the URDF limits (degrees would be far outside).
    for f in frames:
        for j, (lo, hi) in enumerate(JOINT_LIMITS):
            if f[3][j] < lo - 0.05 or f[3][j] > hi + 0.05:
                raise InputError("%s: steps[%s].joint_angles[%d]: %.4f is outside %s's limits [%.4f, %.4f] rad; "
                                 "expected radians in panda_joint1..7 order"
                                 % (src_info, json.dumps(f[1]), j, f[3][j], JOINT_NAMES[j], lo, hi))

    # Read every image first: the source repeats each capture (same bytes, same joints) over
    # several consecutive steps; count those runs and, with --unique, keep one step of each.
    images = []
    for f in frames:
        try:
            images.append(git_show(git_dir, commit, folder + "/" + f[2]))
        except InputError as e:
            raise InputError("%s: steps[%s].img_file names an image that cannot be read: %s"
                             % (src_info, json.dumps(f[1]), e))
    keep, runs = [], 0
    for i, f in enumerate(frames):
        same = i > 0 and images[i] == images[i - 1] and f[3] == frames[i - 1][3]
        mixed = i > 0 and (images[i] == images[i - 1]) != (f[3] == frames[i - 1][3])
        if mixed:
            print("warning: %s: image and joint angles do not change together with the previous step" % f[2], file=sys.stderr)
        if not same:
            runs += 1
        if not (args.unique and same):
            keep.append(i)
    n_steps = len(frames)
    # every step's joint readings, as a recorder beside the camera would log them (the
    # `--joints FILE` of calibrate and adapt, matched to the frames' `timestamp`)
    readings = [(f[0], f[3]) for f in frames]
    frames = [frames[i] for i in keep]
    images = [images[i] for i in keep]

    os.makedirs(args.out, exist_ok=True)
    # A rerun (e.g. with or without --unique) must not leave frames of the previous run behind.
    old = [f for f in os.listdir(args.out) if re.fullmatch(r"[0-9]{6}\.(json|png|jpg)", f)]
    if old:
        print("%s: removing %d frame files of a previous conversion" % (args.out, len(old)), file=sys.stderr)
        for f in old:
            os.remove(os.path.join(args.out, f))
    size = None
    exts = set()
    for n, (t_s, key, img, ja) in enumerate(frames):
        img_path = folder + "/" + img
        data = images[n]
        ext, wh = image_info(data, img_path)
        if size is None:
            size = wh
        elif wh != size:
            raise InputError("%s: image is %dx%d, the first frame's is %dx%d" % (img_path, wh[0], wh[1], size[0], size[1]))
        exts.add(ext)
        stem = "%06d" % n
        with open(os.path.join(args.out, stem + "." + ext), "wb") as fh:
            fh.write(data)
        frame = {
            "camera_data": {
                "location_worldframe": cam_in_base,
                "quaternion_xyzw_worldframe": q_cam_world,
            },
            "objects": [{
                "class": "panda",
                "visibility": 1,
                "location": list(t),
                "quaternion_xyzw": q,
                "keypoints": [],
            }],
            "sim_state": {
                "joints": [{"name": nm, "position": v} for nm, v in zip(JOINT_NAMES, ja)],
            },
            "timestamp": t_s,
        }
        with open(os.path.join(args.out, stem + ".json"), "w") as fh:
            json.dump(frame, fh, indent=1)
            fh.write("\n")

    with open(os.path.join(args.out, "joints.csv"), "w") as fh:
        fh.write("time," + ",".join(JOINT_NAMES) + "\n")
        for t_s, ja in readings:
            fh.write(repr(t_s) + "," + ",".join(repr(v) for v in ja) + "\n")

    W, H = size
    if abs(cx - W / 2) > W / 4 or abs(cy - H / 2) > H / 4:
        print("warning: principal point (%.1f, %.1f) is far from the image centre of %dx%d" % (cx, cy, W, H), file=sys.stderr)
    hfov = math.degrees(2 * math.atan(W / (2 * fx)))
    cam = {"camera_settings": [{
        "id": "",
        "name": "camera",
        "intrinsic_settings": {
            "fx": fx, "fy": fy, "cx": cx, "cy": cy, "s": 0, "hfov": hfov,
            "resolution": {"width": W, "height": H},
        },
        "captured_image_size": {"width": W, "height": H},
    }]}
    with open(os.path.join(args.out, "_camera_settings.json"), "w") as fh:
        json.dump(cam, fh, indent=1)
        fh.write("\n")

    try:
        lic = git_show(git_dir, commit, "LICENSE").decode("utf-8", "replace").splitlines()
        lic_head = "\n".join("> " + l for l in lic[:3])
    except InputError as e:
        lic_head = "> (LICENSE not readable at this commit: %s)" % e
    u0, v0 = fx * t[0] / t[2] + cx, fy * t[1] / t[2] + cy
    dur = ts_sorted[-1] - ts_sorted[0]  # the source's whole span
    fmt = lambda v: "[" + ", ".join("%.9g" % x for x in v) + "]"
    md = """# Source of this folder

- Repository: https://github.com/{repo} (GitHub), read from a bare mirror with `git show`.
- Commit: `{commit}`
- Folder: `{folder}`
- Licence: MIT. First lines of `LICENSE` at that commit:

{lic}

- Converted: {date} by `scripts/real-panda-dataset.py`.
- Frames: {n} ({ext}, {W}x{H}) of the source's {nsteps} steps, {t0} to {t1} unix seconds
  (the source spans {dur:.2f} s); order: {order}.
- Images: `NNNNNN.{ext}` is a byte-for-byte copy of the source image of frame n's step (frame
  n = the n-th kept step in time order; the table at the end lists each frame's source file
  and timestamp).
- Repeats: the {nsteps} steps hold only {runs} distinct captures: runs of about 6 consecutive
  steps ({sps:.1f} steps/s) share the same image bytes and the same joint angles, so the real
  capture rate is about {cap:.1f} per second. {uniq}

## Field mapping

Everything comes from `{folder}/info.json` (one calibration for the whole sequence: the camera
is fixed) and the images beside it.

| DREAM field | source | conversion |
|---|---|---|
| `_camera_settings.json` `intrinsic_settings.fx, fy, cx, cy` | `calibration_info.intrinsic` [[fx,0,cx],[0,fy,cy],[0,0,1]] | none (pixels); `s` = 0 (K[0][1] = 0) |
| `intrinsic_settings.hfov` | fx and the image width | 2 atan(W / (2 fx)) in degrees = {hfov:.4f} |
| `resolution`, `captured_image_size` | the PNG's IHDR width/height | none |
| `objects[0].location` | `calibration_info.extrinsic[0][3:6]` (tx, ty, tz) | none: metres, the base origin in the OpenCV camera frame |
| `objects[0].quaternion_xyzw` | `calibration_info.extrinsic[0][0:3]` (Rodrigues vector r, rad) | R_cam_base = I + sin(th) K + (1-cos(th)) K^2, th = abs(r), K = cross-matrix of r/th; q = quat(R_cam_base * R_UE^T), R_UE = [[0,-1,0],[0,0,-1],[1,0,0]] (so R_cam_base = R(q) * R_UE), w >= 0 |
| `objects[0].keypoints` | none | left empty, to be filled by forward kinematics from the joints and the pose |
| `objects[0].class`, `visibility` | none | "panda", 1 |
| `camera_data.location_worldframe` | the extrinsic | camera origin in the base frame, -R_cam_base^T t, metres |
| `camera_data.quaternion_xyzw_worldframe` | the extrinsic | quat(R_cam_base^T), OpenCV camera axes (as in the DREAM sample fixture) |
| `sim_state.joints[i].position`, i = 1..7 | `steps[ts].joint_angles[i-1]` | none: radians, in the order panda_joint1..7 |
| `timestamp` | the `steps` key | none: unix seconds |

Values: r = {r}, t = {t} m (|t| = {tn:.3f} m), q_xyzw = {q};
the base origin projects to pixel ({u0:.1f}, {v0:.1f}).

## How the conventions were established

- Direction: the repository's `ros_publish.py` (later commits, e.g. 77d62a1 "Publish calibrated
  cTr") publishes this extrinsic as `/calib_ctr`, i.e. cTr = T_camera_robot (the robot base in
  the camera frame), and its README calls it "ground truth camera-to-robot base". The order
  [rvec, tvec] follows from the numbers: only the last three can be a translation in front of
  the camera (tz = {tz:.3f} > 0); the first three would put the base behind it.
- Units: the translation is in metres (|t| = {tn:.2f}, a camera about a metre from the base;
  millimetres would put it 1 mm away). Joint angles are radians: every value lies within the
  Panda's URDF limits (joint 4 in [-3.07, -0.07], all others within +-2.9 / [-0.02, 3.75]).
- Joint names/order: `ros_publish.py` names the 7 entries
  ["panda_joint1", ..., "panda_joint7"] in order. There are no finger/gripper joints in the
  data (7 values per step), so the gripper opening is unknown.
- Geometry (checked for panda_1 at commit 8c44312 when this converter was written, by eye on
  frames 0, 137, 200, 274 at 3x): the base origin projects to about (189.6, 180.4) px,
  on the robot's base plate; the opposite reading (the extrinsic as the camera in the base
  frame) would put it at about (317, 233), the image's bottom-right corner, off the robot.
  Forward kinematics of the URDF (assets/robots/panda/panda.urdf) with these joints puts
  panda_link2 on the shoulder, panda_link4 on the elbow, panda_link6 on the wrist and
  panda_link8 (flange) on the ring where the hand attaches, e.g. flange at (90.5, 96.1) px in
  frame 0 and (106.3, 141.1) px in frame 200.
- Capture code (the author's other repository, tristinxie/ctrnet-robot-pose-estimation-ros,
  `ros_nodes/capture_panda_data.py`): joint angles are `/joint_states` positions [0..6] (the
  two finger joints that franka_ros publishes after them are dropped); images are a
  2048x1536 camera scaled by 0.15625 to 320x240, with fx, fy, cx, cy scaled the same way
  (967.26 * 0.15625 = 151.13); the extrinsic is `TBaseAA` from a MATLAB hand-eye calibration
  file (`calib_ctr.mat`). Image and joints are paired by ROS ApproximateTimeSynchronizer
  (slop 5 s) inside a callback that runs CtRNet, and a 30 Hz loop records the latest pair,
  hence the repeated steps; within a pair, image and joints change together.
- On the flange: a Franka hand holding a checkerboard calibration target (with a blue disc
  sticker on the hand); no finger state is recorded.
""".format(repo=REPO, commit=commit, folder=folder, lic=lic_head,
           date=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
           n=len(frames), ext="/".join(sorted(exts)), W=W, H=H, t0=frames[0][1], t1=frames[-1][1],
           dur=dur, order=order_note, nsteps=n_steps, runs=runs,
           cap=runs / dur if dur > 0 else 0.0, sps=(n_steps - 1) / dur if dur > 0 else 0.0,
           uniq=("This folder keeps the first step of each run (--unique)." if args.unique
                 else "This folder keeps every step (no --unique), so each capture appears several times."), hfov=hfov,
           r=fmt(rvec), t=fmt(t), tn=math.sqrt(sum(x * x for x in t)), q=fmt(q), u0=u0, v0=v0, tz=t[2])
    md += "\n## Frames\n\n| frame | source img_file | step key (unix s) |\n|---|---|---|\n"
    md += "".join("| %06d | %s | %s |\n" % (n, f[2], f[1]) for n, f in enumerate(frames))
    with open(os.path.join(args.out, "SOURCE.md"), "w") as fh:
        fh.write(md)
    print("%s: %d frames of %d steps (%d distinct captures) (%s, %dx%d), fx=%.3f fy=%.3f cx=%.3f cy=%.3f, base origin -> pixel (%.1f, %.1f)"
          % (args.out, len(frames), n_steps, runs, "/".join(sorted(exts)), W, H, fx, fy, cx, cy, u0, v0))


def main():
    ap = argparse.ArgumentParser(description="Convert tristinxie/panda_dataset into a DREAM folder.")
    ap.add_argument("--git-dir", required=True, help="bare git mirror of tristinxie/panda_dataset")
    ap.add_argument("--out", required=True, help="output DREAM folder (created)")
    ap.add_argument("--commit", default=DEFAULT_COMMIT, help="commit holding the folder (default %(default)s)")
    ap.add_argument("--folder", default=DEFAULT_FOLDER, help="episode folder in the repository (default %(default)s)")
    ap.add_argument("--unique", action="store_true",
                    help="keep only the first step of each run of steps with the same image bytes and joint angles "
                         "(the source repeats each capture for about 6 steps)")
    args = ap.parse_args()
    try:
        convert(args)
    except InputError as e:
        print("error: %s" % e, file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
