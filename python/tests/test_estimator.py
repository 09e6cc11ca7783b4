"""The Python package against the CLI: the same frames give the same lines, byte for byte,
and the arrays hold the numbers of those lines."""

import json
import sys
import threading
import time

import numpy as np
import pytest

import robokeygen


def quat_matrix(x, y, z, w):
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def check_arrays(r, line: dict):
    """The result's arrays carry the numbers of its line."""
    assert r.ok == line["ok"]
    if not r.ok:
        assert r.error == line["error"] and r.pose is None and r.joints is None
        return
    pose = r.pose
    assert pose.shape == (4, 4) and pose.dtype == np.float64
    assert np.array_equal(pose[:3, 3], line["pose"]["translation"])
    assert np.allclose(pose[:3, :3], quat_matrix(*line["pose"]["quaternion_xyzw"]), atol=1e-12)
    assert np.array_equal(pose[3], [0, 0, 0, 1])
    assert r.joint_names == list(line["joints"])
    assert np.array_equal(r.joints, list(line["joints"].values()))
    assert r.spread_m == line["spread_m"] and r.residual_px == line["residual_px"]
    # the metric keypoints of the line are rows of keypoints_3d (one name may stand for a
    # model point under another of its names; the line's values are the same points)
    pts = r.keypoints_3d
    assert pts.shape == (len(r.keypoint_names), 3)
    for name, p in line["keypoints"].items():
        assert np.min(np.abs(pts - np.array(p)).max(axis=1)) < 1e-12, name
    if "keypoints_2d" in line:
        assert r.keypoint_names == list(line["keypoints_2d"])
        assert np.array_equal(r.keypoints_2d, list(line["keypoints_2d"].values()))
        c = r.confidence
        assert c.shape == (len(r.keypoint_names),) and ((0 <= c) & (c <= 1)).all()
        assert r.mean_confidence == line["confidence"]


def test_single_frames_equal_the_cli_lines(clip, cli_lines, estimator):
    for i, name in enumerate(clip.frames):
        img = robokeygen.read_image(clip.image(name))
        assert img.shape == (clip.size[1], clip.size[0], 3) and img.dtype == np.uint8
        # robokeygen estimate numbers a folder's frames from 1: the sampler's noise
        r = estimator.estimate(img, clip.k, frame_id=i + 1)
        want = cli_lines["single"][f"seq0000/{name}"]
        assert r.to_json(f"seq0000/{name}") == want
        check_arrays(r, json.loads(want))
        assert not r.tracked


def test_a_camera_matrix_and_a_strided_image_give_the_same_answer(clip, estimator):
    name = clip.frames[0]
    img = robokeygen.read_image(clip.image(name))
    fx, fy, cx, cy = clip.k
    a = estimator.estimate(img, clip.k, frame_id=1)
    k3 = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    b = estimator.estimate(img, k3, frame_id=1)
    # the same pixels through a reversed view of a BGR copy (what OpenCV users pass)
    bgr = np.ascontiguousarray(img[..., ::-1])
    c = estimator.estimate(bgr[..., ::-1], [fx, fy, cx, cy], frame_id=1)
    assert a.to_json() == b.to_json() == c.to_json()


def test_a_tracker_over_the_clip_equals_estimate_online(clip, cli_lines, estimator):
    tracker = robokeygen.Tracker(estimator)
    assert not tracker.is_tracking
    got = []
    for name in clip.frames:
        r = tracker.estimate(robokeygen.read_image(clip.image(name)), clip.k)
        want = cli_lines["online"][f"seq0000/{name}"]
        assert r.to_json(f"seq0000/{name}") == want, name
        check_arrays(r, json.loads(want))
        got.append(r)
    # a tracked frame started from the previous answer, as in the CLI's run
    assert any(r.tracked for r in got[1:]) == any(json.loads(cli_lines["online"][f"seq0000/{n}"])["ok"] for n in clip.frames[:-1])
    # reset: the next frame starts afresh, so it is the single-frame answer
    tracker.reset()
    assert not tracker.is_tracking
    img = robokeygen.read_image(clip.image(clip.frames[0]))
    assert tracker.estimate(img, clip.k, frame_id=1).to_json() == estimator.estimate(img, clip.k, frame_id=1).to_json()
    assert estimator.tracker().estimate(img, clip.k).to_json() == estimator.estimate(img, clip.k, frame_id=1).to_json()


def own_detections(clip, name, names):
    """The frame's projected_location per model point: a stand-in for the user's detector."""
    kps = {k["name"]: k["projected_location"] for k in clip.frame_json(name)["objects"][0]["keypoints"]}
    return np.array([kps[n] for n in names], dtype=np.float64)


def test_lift_equals_the_cli_lines(clip, cli_lines, estimator):
    names = estimator.keypoint_names
    for i, name in enumerate(clip.frames):
        kps = own_detections(clip, name, names)
        # the CLI's lines come from batches of the whole folder; a frame's answer is its own
        r = robokeygen.lift(kps, (*clip.k, *clip.size), backend="cpu")
        want = cli_lines["lift"][f"seq0000/{name}"]
        assert r.to_json(f"seq0000/{name}") == want
        check_arrays(r, json.loads(want))
        assert r.keypoints_2d is None and r.confidence is None
        # the same with the size apart, and whatever frame_id says
        assert robokeygen.lift(kps, clip.k, image_size=clip.size, frame_id=i + 1000, backend="cpu").to_json() == r.to_json()


def test_lift_weighs_keypoints_by_their_confidence(clip, estimator):
    """Confidences of 1 change nothing; doubting four keypoints moved far off brings the
    answer nearer the one their true positions give."""
    names = estimator.keypoint_names
    name = clip.frames[0]
    kps = own_detections(clip, name, names)
    size = (*clip.k, *clip.size)
    plain = robokeygen.lift(kps, size, frame_id=1, backend="cpu")
    assert robokeygen.lift(kps, size, frame_id=1, confidence=np.ones(len(names)), backend="cpu").to_json() == plain.to_json()
    off = kps.copy()
    bad = [2, 7, 10, 13]
    off[bad] += 25.0
    conf = np.ones(len(names))
    conf[bad] = 0.2
    trusting = robokeygen.lift(off, size, frame_id=1, backend="cpu")
    doubting = robokeygen.lift(off, size, frame_id=1, confidence=conf, backend="cpu")
    assert trusting.ok and doubting.ok
    err = lambda r: np.abs(r.keypoints_3d - plain.keypoints_3d).max()
    assert err(doubting) < err(trusting), (err(doubting), err(trusting))


def test_lift_with_a_mask(clip, estimator):
    names = estimator.keypoint_names
    kps = own_detections(clip, clip.frames[0], names)
    seen = np.ones(len(names), dtype=bool)
    seen[1::2] = False
    kps[~seen] = np.nan  # masked rows are not read
    r = robokeygen.lift(kps, (*clip.k, *clip.size), mask=seen, backend="cpu")
    assert r.ok, r.error
    few = np.zeros(len(names), dtype=bool)
    few[::2][:3] = True
    r = robokeygen.lift(kps, (*clip.k, *clip.size), mask=few, backend="cpu")
    assert not r.ok and "only 3 keypoints observed" in r.error and r.pose is None


def test_forward_kinematics():
    fk = robokeygen.forward_kinematics(np.zeros(7))
    assert np.array_equal(fk["panda_link0"], np.eye(4))
    # Franka's published kinematics: joint 2 sits 0.333 m above the base
    assert np.allclose(fk["panda_link1"][:3, 3], [0, 0, 0.333])
    q = np.array([0.3, -0.5, 0.2, -2.0, 0.1, 1.6, 0.7])
    a, b = robokeygen.forward_kinematics(q), robokeygen.forward_kinematics(list(q))
    assert all(np.array_equal(a[k], b[k]) for k in a)
    # a rotated first joint turns link 1 about z
    r = a["panda_link1"][:3, :3]
    assert np.allclose(r, [[np.cos(0.3), -np.sin(0.3), 0], [np.sin(0.3), np.cos(0.3), 0], [0, 0, 1]])


def test_the_gil_is_released_while_the_engine_computes(clip, estimator):
    img = robokeygen.read_image(clip.image(clip.frames[0]))
    # no forced switches: another thread runs only when this one lets go of the GIL, so the
    # counter moves during the call only if the engine released it
    old = sys.getswitchinterval()
    sys.setswitchinterval(1000.0)
    count, stop = [0], threading.Event()

    def counter():
        while not stop.is_set():
            count[0] += 1
            time.sleep(0)  # lets go of the GIL each time round

    t = threading.Thread(target=counter)
    try:
        t.start()
        time.sleep(0.05)
        before = count[0]
        estimator.estimate(img, clip.k)
        during = count[0] - before
    finally:
        stop.set()
        t.join()
        sys.setswitchinterval(old)
    assert during > 0
