"""Bad input raises clear errors (what was given, what was expected), never crashes."""

import numpy as np
import pytest

import robokeygen

K = (262.5, 262.5, 160.0, 120.0)


@pytest.fixture(scope="module")
def img():
    return np.zeros((240, 320, 3), dtype=np.uint8)


@pytest.mark.parametrize(
    "image, error, says",
    [
        (np.zeros((240, 320, 3), dtype=np.float64), TypeError, "dtype float64"),
        (np.zeros((240, 320, 3), dtype=np.uint16), TypeError, "dtype"),
        (np.zeros((240, 320), dtype=np.uint8), ValueError, "shape [240, 320]"),
        (np.zeros((240, 320, 4), dtype=np.uint8), ValueError, "shape [240, 320, 4]"),
        (np.zeros((0, 320, 3), dtype=np.uint8), ValueError, "shape [0, 320, 3]"),
        ([[[0, 0, 0]]], TypeError, "got list"),
        ("frame.png", TypeError, "got str"),
    ],
)
def test_bad_images(estimator, image, error, says):
    with pytest.raises(error) as e:
        estimator.estimate(image, K)
    assert says in str(e.value) and "(H, W, 3) uint8" in str(e.value)


@pytest.mark.parametrize(
    "k, error, says",
    [
        ((float("nan"), 262.5, 160.0, 120.0), ValueError, "fx = NaN: expected a finite focal length > 0"),
        ((262.5, -1.0, 160.0, 120.0), ValueError, "fy = -1: expected a finite focal length > 0"),
        ((262.5, 262.5, float("inf"), 120.0), ValueError, "cx = inf: expected a finite principal point"),
        ((262.5, 262.5, 160.0), ValueError, "shape [3]"),
        ([[262.5, 1.0, 160.0], [0, 262.5, 120.0], [0, 0, 1]], ValueError, "no skew"),
        ("fx", TypeError, "intrinsics: expected fx, fy, cx, cy or a 3x3 camera matrix"),
        ((262.5, 262.5, 160.0, 120.0, 640, 480), ValueError, "intrinsics say 640x480; the image is 320x240"),
    ],
)
def test_bad_intrinsics(estimator, img, k, error, says):
    with pytest.raises(error) as e:
        estimator.estimate(img, k)
    assert says in str(e.value)


def test_a_tracker_refuses_bad_input_and_keeps_going(estimator, img):
    t = estimator.tracker()
    with pytest.raises(ValueError):
        t.estimate(img, (0.0, 262.5, 160.0, 120.0))
    # a blank frame is no error of the call: the engine's answer says why it has none
    r = t.estimate(img, K)
    assert r.ok is False and r.error and r.pose is None and not t.is_tracking


def test_bad_lift_input(estimator):
    n = len(estimator.keypoint_names)
    kps = np.full((n, 2), 100.0)
    with pytest.raises(ValueError, match=r"image size is needed"):
        robokeygen.lift(kps, K)
    with pytest.raises(ValueError, match=rf"shape \[{n - 1}, 2\]; expected \({n}, 2\)"):
        robokeygen.lift(kps[1:], K, image_size=(320, 240))
    bad = kps.copy()
    bad[2, 0] = np.nan
    with pytest.raises(ValueError, match=r"keypoints_2d\[2\] \(.*\) = \[NaN, 100\]: expected finite pixel coordinates"):
        robokeygen.lift(bad, K, image_size=(320, 240))
    with pytest.raises(TypeError, match=r"mask: dtype int64"):
        robokeygen.lift(kps, K, image_size=(320, 240), mask=np.ones(n, dtype=np.int64))
    with pytest.raises(TypeError, match=r"mask: .*shape \[3\]"):
        robokeygen.lift(kps, K, image_size=(320, 240), mask=[True, False, True])
    with pytest.raises(ValueError, match=r"fx = NaN"):
        robokeygen.lift(kps, (float("nan"), 1.0, 1.0, 1.0), image_size=(320, 240))
    with pytest.raises(ValueError, match=r"intrinsics say 320x240; image_size says 640x480"):
        robokeygen.lift(kps, (*K, 320, 240), image_size=(640, 480))
    with pytest.raises(ValueError, match=r"width = 0.5: expected a whole number of pixels"):
        robokeygen.lift(kps, (*K, 0.5, 240))
    with pytest.raises(ValueError, match=r'backend "tpu": expected "auto", "cpu" or "gpu"'):
        robokeygen.lift(kps, (*K, 320, 240), backend="tpu")
    with pytest.raises(ValueError, match=rf"confidence: shape \[{n - 1}\]; expected \({n},\)"):
        robokeygen.lift(kps, (*K, 320, 240), confidence=np.ones(n - 1))
    conf = np.ones(n)
    conf[3] = 1.5
    with pytest.raises(ValueError, match=r"confidence\[3\] \(.*\) = 1.5: expected a number in \[0, 1\]"):
        robokeygen.lift(kps, (*K, 320, 240), confidence=conf)


def test_bad_joints():
    with pytest.raises(ValueError, match=r"joints: shape \[3\]; expected \(7,\): one angle per joint \[\"panda_joint1\""):
        robokeygen.forward_kinematics([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"joints\[4\] \(panda_joint5\) = inf: expected a finite angle"):
        robokeygen.forward_kinematics([0, 0, 0, 0, np.inf, 0, 0])
    with pytest.raises(TypeError, match=r"joints: expected a 1-D array of joint angles"):
        robokeygen.forward_kinematics(["a"] * 7)


def test_engine_errors_name_the_file(tmp_path):
    missing = tmp_path / "no-weights"
    with pytest.raises(robokeygen.Error) as e:
        robokeygen.Estimator(weights=missing, backend="cpu")
    assert str(missing) in str(e.value)
    assert isinstance(e.value, RuntimeError)
    with pytest.raises(robokeygen.Error, match=str(tmp_path / "robot.json")):
        robokeygen.Estimator(robot=tmp_path, backend="cpu")
    with pytest.raises(ValueError, match=r'backend "tpu"'):
        robokeygen.Estimator(backend="tpu")
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"not a jpeg")
    with pytest.raises(robokeygen.Error, match=rf"{broken}: not an image in a known format"):
        robokeygen.read_image(broken)
    with pytest.raises(robokeygen.Error, match=rf"{tmp_path / 'none.png'}: cannot read the image"):
        robokeygen.read_image(tmp_path / "none.png")
