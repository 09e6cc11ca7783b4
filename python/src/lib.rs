//! The `robokeygen` Python module: the engine's Rust API behind PyO3, call for call.
//!
//! - `Estimator.estimate` is `robokeygen::estimate::Estimator::estimate`, `Tracker.estimate`
//!   the engine's `Tracker::estimate`, `lift` is `Lifter::lift` on one frame, and
//!   `forward_kinematics` is `Chain::fk`. Nothing of the pipeline is redone here: this
//!   file turns numpy arrays into the engine's structs and its answers back into arrays.
//! - Each answer carries the prediction line the CLI writes for it (`Estimate.to_json`), and
//!   `ok` / `error` come from that line, so a frame fails here exactly when the CLI records
//!   it as failed.
//! - The GIL is released while the engine computes (`Python::detach`), so Python threads
//!   (a camera reader, a UI) run meanwhile.
//! - Bad arguments (dtype, shape, non-finite numbers) raise `TypeError` / `ValueError`
//!   before the engine runs; the engine's own failures to load or run raise
//!   `robokeygen.Error` (a `RuntimeError`) with its message (file, field, what was expected).

use glam::{DAffine3, DMat4, DVec2};
use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDescrMethods, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use robokeygen::camera::Intrinsics;
use robokeygen::data::preds::Prediction;
use robokeygen::estimate::run::estimate_line;
use robokeygen::estimate::{Estimate as EngineEstimate, Estimator as Engine, Frame};
use robokeygen::lift::run::prediction_line;
use robokeygen::lift::{builtin_weights_dir, Backend, FrameInput, LiftModels, LiftOptions, Lifted, Lifter};
use robokeygen::robot::{PackageMap, RobotModel};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

pyo3::create_exception!(robokeygen, Error, PyRuntimeError, "The engine could not load or run; the message is the engine's (file, field, what was expected).");

fn engine_err(e: anyhow::Error) -> PyErr {
    Error::new_err(format!("{e:#}"))
}

fn backend(name: &str) -> PyResult<Backend> {
    match name {
        "auto" => Ok(Backend::Auto),
        "cpu" => Ok(Backend::Cpu),
        "gpu" => Ok(Backend::Gpu),
        _ => Err(PyValueError::new_err(format!("backend {name:?}: expected \"auto\", \"cpu\" or \"gpu\""))),
    }
}

fn robot_dir(robot: Option<PathBuf>) -> PathBuf {
    robot.unwrap_or_else(RobotModel::builtin_panda_dir)
}

fn load_robot(robot: Option<PathBuf>) -> PyResult<RobotModel> {
    RobotModel::load(&robot_dir(robot), &PackageMap::from_env()).map_err(engine_err)
}

// ------------------------------------------------------------------------------------
// numpy in

/// `obj` as a float64 numpy array (lists, tuples and arrays of any real dtype).
fn float_array<'py>(py: Python<'py>, obj: &Bound<'py, PyAny>, what: &str, expected: &str) -> PyResult<Bound<'py, PyUntypedArray>> {
    let np = py.import("numpy")?;
    let kw = PyDict::new(py);
    kw.set_item("dtype", np.getattr("float64")?)?;
    let arr = np
        .call_method("asarray", (obj,), Some(&kw))
        .map_err(|_| PyTypeError::new_err(format!("{what}: expected {expected} (numbers), got {}", type_name(obj))))?;
    Ok(arr.cast_into::<PyUntypedArray>()?)
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "an object".into())
}

fn float_values(arr: &Bound<'_, PyUntypedArray>) -> PyResult<Vec<f64>> {
    let a = arr.cast::<numpy::PyArrayDyn<f64>>()?.readonly();
    Ok(a.as_array().iter().copied().collect())
}

/// fx, fy, cx, cy from four numbers or a 3x3 camera matrix; width and height too when
/// given as six numbers (fx, fy, cx, cy, width, height).
fn parse_intrinsics(py: Python<'_>, obj: &Bound<'_, PyAny>) -> PyResult<([f64; 4], Option<(u32, u32)>)> {
    const EXPECTED: &str = "fx, fy, cx, cy or a 3x3 camera matrix";
    let arr = float_array(py, obj, "intrinsics", EXPECTED)?;
    let shape = arr.shape().to_vec();
    let v = float_values(&arr)?;
    match shape.as_slice() {
        [4] => Ok(([v[0], v[1], v[2], v[3]], None)),
        [6] => {
            let size = |x: f64, n: &str| -> PyResult<u32> {
                if x.is_finite() && x >= 1.0 && x.fract() == 0.0 && x <= u32::MAX as f64 {
                    Ok(x as u32)
                } else {
                    Err(PyValueError::new_err(format!("intrinsics: {n} = {x}: expected a whole number of pixels >= 1")))
                }
            };
            Ok(([v[0], v[1], v[2], v[3]], Some((size(v[4], "width")?, size(v[5], "height")?))))
        }
        [3, 3] => {
            // a pinhole camera without skew: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
            if v[1] != 0.0 || v[3] != 0.0 || v[6] != 0.0 || v[7] != 0.0 || v[8] != 1.0 {
                return Err(PyValueError::new_err(format!(
                    "intrinsics: 3x3 matrix {:?}: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)",
                    [&v[0..3], &v[3..6], &v[6..9]]
                )));
            }
            Ok(([v[0], v[4], v[2], v[5]], None))
        }
        s => Err(PyValueError::new_err(format!("intrinsics: shape {s:?}: expected {EXPECTED} (shape (4,) or (3, 3))"))),
    }
}

fn intrinsics(f: [f64; 4], width: u32, height: u32) -> PyResult<Intrinsics> {
    let k = Intrinsics { fx: f[0], fy: f[1], cx: f[2], cy: f[3], width, height };
    k.validate("intrinsics").map_err(|e| PyValueError::new_err(format!("{e:#}")))?;
    Ok(k)
}

/// An (H, W, 3) uint8 RGB array as the engine's image (any strides; copied).
fn rgb_image(obj: &Bound<'_, PyAny>) -> PyResult<image::RgbImage> {
    const EXPECTED: &str = "expected an (H, W, 3) uint8 RGB numpy array (an OpenCV image is BGR: pass img[..., ::-1])";
    let arr = obj.cast::<PyUntypedArray>().map_err(|_| PyTypeError::new_err(format!("image: got {}; {EXPECTED}", type_name(obj))))?;
    let dtype = arr.dtype();
    if !dtype.is_equiv_to(&numpy::dtype::<u8>(obj.py())) {
        return Err(PyTypeError::new_err(format!("image: dtype {}; {EXPECTED}", dtype.str()?)));
    }
    let shape = arr.shape();
    if shape.len() != 3 || shape[2] != 3 || shape[0] == 0 || shape[1] == 0 {
        return Err(PyValueError::new_err(format!("image: shape {shape:?}; {EXPECTED}")));
    }
    let (h, w) = (shape[0], shape[1]);
    let side = robokeygen::util::MAX_IMAGE_SIDE as usize;
    if h > side || w > side {
        return Err(PyValueError::new_err(format!("image: {w}x{h} pixels; expected sides up to {side}")));
    }
    let a = arr.cast::<PyArray3<u8>>()?.readonly();
    let bytes: Vec<u8> = match a.as_slice() {
        Ok(s) => s.to_vec(),
        Err(_) => a.as_array().iter().copied().collect(), // logical (row-major) order
    };
    Ok(image::RgbImage::from_raw(w as u32, h as u32, bytes).expect("h x w x 3 bytes"))
}

fn frame(py: Python<'_>, image: &Bound<'_, PyAny>, k: &Bound<'_, PyAny>, id: u64) -> PyResult<Frame> {
    let rgb = rgb_image(image)?;
    let (f, size) = parse_intrinsics(py, k)?;
    if let Some((w, h)) = size {
        if (w, h) != rgb.dimensions() {
            return Err(PyValueError::new_err(format!("intrinsics say {w}x{h}; the image is {}x{}", rgb.width(), rgb.height())));
        }
    }
    Ok(Frame { intrinsics: intrinsics(f, rgb.width(), rgb.height())?, rgb, id })
}

// ------------------------------------------------------------------------------------
// numpy out

fn mat4<'py>(py: Python<'py>, t: &DAffine3) -> Bound<'py, PyArray2<f64>> {
    let m = DMat4::from(*t);
    Array2::from_shape_fn((4, 4), |(r, c)| m.col(c)[r]).into_pyarray(py)
}

fn rows<'py, const N: usize>(py: Python<'py>, v: impl ExactSizeIterator<Item = [f64; N]>) -> Bound<'py, PyArray2<f64>> {
    let n = v.len();
    Array2::from_shape_vec((n, N), v.flatten().collect()).expect("n x N values").into_pyarray(py)
}

/// One frame's answer: the engine's result and the line the CLI writes for it.
#[pyclass(frozen, module = "robokeygen")]
struct Estimate {
    line: Prediction,
    pose: Option<DAffine3>,
    joints: Vec<f64>,
    keypoints_2d: Option<Vec<DVec2>>,
    confidence: Option<Vec<f32>>,
    keypoints_3d: Vec<glam::DVec3>,
    tracked: bool,
    ms: Vec<(String, f64)>,
    joint_names: Vec<String>,
    keypoint_names: Vec<String>,
}

impl Estimate {
    fn from_engine(robot: &RobotModel, r: &anyhow::Result<EngineEstimate>) -> Estimate {
        let line = estimate_line(robot, "", r, false);
        let mut out = Estimate::empty(robot, line);
        if let (Ok(e), true) = (r, out.line.ok) {
            out.pose = Some(e.pose);
            out.joints = e.joints.clone();
            out.keypoints_2d = Some(e.keypoints_2d.clone());
            out.confidence = Some(e.confidence.clone());
            out.keypoints_3d = e.keypoints_3d.clone();
            out.tracked = e.tracked;
            out.ms = e.ms.clone();
        }
        out
    }

    fn from_lift(robot: &RobotModel, r: &anyhow::Result<Lifted>) -> Estimate {
        let line = prediction_line(robot, "", r, false);
        let mut out = Estimate::empty(robot, line);
        if let (Ok(l), true) = (r, out.line.ok) {
            out.pose = Some(l.pose);
            out.joints = l.q.clone();
            out.keypoints_3d = robot.model_points_cam(&l.pose, &l.q);
            out.ms = l.ms.named();
        }
        out
    }

    fn empty(robot: &RobotModel, line: Prediction) -> Estimate {
        Estimate {
            line,
            pose: None,
            joints: Vec::new(),
            keypoints_2d: None,
            confidence: None,
            keypoints_3d: Vec::new(),
            tracked: false,
            ms: Vec::new(),
            joint_names: robot.chain.dof_names(),
            keypoint_names: robot.keypoints.points.iter().map(|p| p.names[0].clone()).collect(),
        }
    }
}

#[pymethods]
impl Estimate {
    /// Whether the frame has an answer (false: see `error`), as the CLI's `ok`.
    #[getter]
    fn ok(&self) -> bool {
        self.line.ok
    }

    /// Why the frame has no answer (the engine's message), else None.
    #[getter]
    fn error(&self) -> Option<String> {
        self.line.error.clone()
    }

    /// T_cam_base, 4x4 float64: robot base frame to camera frame (OpenCV axes: x right,
    /// y down, z forward), metres. None when not ok.
    #[getter]
    fn pose<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        self.pose.as_ref().map(|t| mat4(py, t))
    }

    /// Joint angles, radians, in the order of `joint_names`. None when not ok.
    #[getter]
    fn joints<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f64>>> {
        self.pose.map(|_| PyArray1::from_slice(py, &self.joints))
    }

    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.joint_names.clone()
    }

    /// Detected keypoints, (K, 2) float64 image pixels, in the order of `keypoint_names`.
    /// None when not ok, and for `lift` (its keypoints are the caller's).
    #[getter]
    fn keypoints_2d<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        self.keypoints_2d.as_ref().map(|v| rows(py, v.iter().map(|p| p.to_array())))
    }

    /// The detector's confidence per keypoint, (K,) float64 in [0, 1]; None as `keypoints_2d`.
    #[getter]
    fn confidence<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f64>>> {
        self.confidence.as_ref().map(|c| Array1::from_iter(c.iter().map(|&v| v as f64)).into_pyarray(py))
    }

    /// The mean detector confidence (the CLI line's `confidence`); None as `keypoints_2d`.
    #[getter]
    fn mean_confidence(&self) -> Option<f64> {
        self.line.confidence
    }

    /// Every model point in the camera frame from the pose and joints, (K, 3) metres, in the
    /// order of `keypoint_names`. None when not ok.
    #[getter]
    fn keypoints_3d<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        self.pose.map(|_| rows(py, self.keypoints_3d.iter().map(|p| p.to_array())))
    }

    #[getter]
    fn keypoint_names(&self) -> Vec<String> {
        self.keypoint_names.clone()
    }

    /// How far the lifted candidates disagree, metres (the CLI's `spread_m`).
    #[getter]
    fn spread_m(&self) -> Option<f64> {
        self.line.spread_m
    }

    /// RMS reprojection error of the fitted robot, pixels (the CLI's `residual_px`).
    #[getter]
    fn residual_px(&self) -> Option<f64> {
        self.line.residual_px
    }

    /// Whether the frame started from the previous frame's answer (a Tracker's).
    #[getter]
    fn tracked(&self) -> bool {
        self.tracked
    }

    /// Milliseconds per stage (the CLI's `ms` with `--timings`).
    #[getter]
    fn ms(&self) -> Vec<(String, f64)> {
        self.ms.clone()
    }

    /// The JSON line `robokeygen estimate` (or, for `lift`'s answers, `robokeygen lift`)
    /// writes for this frame, under the name `frame`, without timings.
    #[pyo3(signature = (frame = ""))]
    fn to_json(&self, frame: &str) -> PyResult<String> {
        let mut line = self.line.clone();
        line.frame = frame.to_string();
        serde_json_line(&line)
    }

    fn __repr__(&self) -> String {
        match (&self.line.error, self.line.residual_px) {
            (Some(e), _) => format!("Estimate(ok=False, error={e:?})"),
            (None, r) => format!("Estimate(ok=True, residual_px={:.2}, spread_m={:.3}, tracked={})", r.unwrap_or(f64::NAN), self.line.spread_m.unwrap_or(f64::NAN), self.tracked),
        }
    }
}

/// The line as the CLI writes it (`PredictionWriter::write_line`: serde_json, compact).
fn serde_json_line(p: &Prediction) -> PyResult<String> {
    serde_json::to_string(p).map_err(|e| Error::new_err(format!("cannot encode the line: {e}")))
}

// ------------------------------------------------------------------------------------
// Estimator, Tracker

/// Pose and joint angles of the robot arm from RGB images (detector, lifting, fitting).
///
/// `robot`: a robot folder (robot.json + URDF), default the built-in Panda; `weights`: a
/// weights folder (detector.*, lift.*, angles.*), default the shipped Panda weights;
/// `backend`: "auto" (the GPU on a hardware adapter, else the CPU), "cpu" or "gpu".
#[pyclass(frozen, module = "robokeygen")]
struct Estimator {
    engine: Engine,
    backend: String,
}

#[pymethods]
impl Estimator {
    #[new]
    #[pyo3(signature = (robot = None, weights = None, backend = "auto"))]
    fn new(py: Python<'_>, robot: Option<PathBuf>, weights: Option<PathBuf>, backend: &str) -> PyResult<Estimator> {
        let b = self::backend(backend)?;
        let weights = weights.unwrap_or_else(builtin_weights_dir);
        let robot = robot_dir(robot);
        let engine = py.detach(|| Engine::load(&weights, &robot, b)).map_err(engine_err)?;
        let backend = engine.detector.backend_name();
        Ok(Estimator { engine, backend })
    }

    /// Estimates one frame on its own. `image`: (H, W, 3) uint8 RGB; `intrinsics`: fx, fy,
    /// cx, cy or a 3x3 camera matrix, pixels; `frame_id`: kept for compatibility, no
    /// effect (a frame on its own draws the sampler's noise from its content). A frame the
    /// engine cannot answer gives `ok=False` with the reason, as the CLI's line does.
    #[pyo3(signature = (image, intrinsics, frame_id = 0))]
    fn estimate(&self, py: Python<'_>, image: &Bound<'_, PyAny>, intrinsics: &Bound<'_, PyAny>, frame_id: u64) -> PyResult<Estimate> {
        let frame = frame(py, image, intrinsics, frame_id)?;
        let engine = &self.engine;
        Ok(py.detach(|| {
            let r = engine.estimate(&frame);
            Estimate::from_engine(&engine.robot, &r)
        }))
    }

    /// Milliseconds of the Rust API's own `Estimator::estimate` on this frame, timed in Rust
    /// (the frame converted beforehand, untimed): the reference `python/bench_estimate.py`
    /// interleaves with `estimate` in one process, so that both meet the same load.
    #[pyo3(signature = (image, intrinsics, frame_id = 0))]
    fn _rust_api_ms(&self, py: Python<'_>, image: &Bound<'_, PyAny>, intrinsics: &Bound<'_, PyAny>, frame_id: u64) -> PyResult<f64> {
        let frame = frame(py, image, intrinsics, frame_id)?;
        let engine = &self.engine;
        Ok(py.detach(|| {
            let t = std::time::Instant::now();
            let r = engine.estimate(&frame);
            let ms = t.elapsed().as_secs_f64() * 1e3;
            drop(std::hint::black_box(r));
            ms
        }))
    }

    /// A tracker for a video (online mode) over this estimator.
    fn tracker(slf: Bound<'_, Self>) -> Tracker {
        Tracker::new(slf.unbind())
    }

    /// Joint names, the order of `Estimate.joints`.
    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.engine.robot.chain.dof_names()
    }

    /// Model point names, the order of `Estimate.keypoints_2d` (the first of each point's names).
    #[getter]
    fn keypoint_names(&self) -> Vec<String> {
        self.engine.robot.keypoints.points.iter().map(|p| p.names[0].clone()).collect()
    }

    /// Where the networks run, e.g. "cpu (candle)".
    #[getter]
    fn backend(&self) -> String {
        self.backend.clone()
    }

    fn __repr__(&self) -> String {
        format!("Estimator(robot={:?}, backend={:?})", self.engine.robot.chain.name, self.backend)
    }
}

/// Online estimation over a video: each frame starts from the previous frame's keypoints
/// (the detector's crop and prior) and answer (the lift's warm start), as
/// `robokeygen estimate --mode online`; the track is dropped, and the next frame starts
/// afresh, on a failed frame or one past the estimator's limits.
#[pyclass(module = "robokeygen")]
struct Tracker {
    est: Py<Estimator>,
    /// The last frame's line and camera: what the engine's tracker carries to the next
    /// frame (`Tracker::follow`), so this one tracks exactly as the engine's does.
    last: Option<(Prediction, Intrinsics)>,
    frames: u64,
}

impl Tracker {
    fn new(est: Py<Estimator>) -> Tracker {
        Tracker { est, last: None, frames: 0 }
    }
}

#[pymethods]
impl Tracker {
    #[new]
    fn py_new(estimator: Py<Estimator>) -> Tracker {
        Tracker::new(estimator)
    }

    /// Estimates the next frame of the video. `frame_id` defaults to the number of frames
    /// this tracker has seen plus one (what `robokeygen estimate` gives a one-sequence
    /// folder's frames).
    #[pyo3(signature = (image, intrinsics, frame_id = None))]
    fn estimate(&mut self, py: Python<'_>, image: &Bound<'_, PyAny>, intrinsics: &Bound<'_, PyAny>, frame_id: Option<u64>) -> PyResult<Estimate> {
        let frame = frame(py, image, intrinsics, frame_id.unwrap_or(self.frames + 1))?;
        let est = self.est.get();
        let engine = &est.engine;
        let last = self.last.take();
        let (out, line) = py.detach(|| {
            let mut t = engine.tracker();
            if let Some((line, k)) = &last {
                t.follow(line, k);
            }
            let r = t.estimate(&frame);
            let out = Estimate::from_engine(&engine.robot, &r);
            let line = out.line.clone();
            (out, line)
        });
        self.last = Some((line, frame.intrinsics));
        self.frames += 1;
        Ok(out)
    }

    /// Drops the track: the next frame starts afresh.
    fn reset(&mut self) {
        self.last = None;
    }

    /// Whether the next frame will start from this one's answer.
    #[getter]
    fn is_tracking(&self) -> bool {
        let est = self.est.get();
        let mut t = est.engine.tracker();
        if let Some((line, k)) = &self.last {
            t.follow(line, k);
        }
        t.is_tracking()
    }
}

// ------------------------------------------------------------------------------------
// lift, forward_kinematics, read_image

/// The robot and lifting networks of a (robot, weights, backend), loaded once per process.
struct LiftEngine {
    robot: RobotModel,
    models: LiftModels,
}

fn lift_engine(py: Python<'_>, robot: Option<PathBuf>, weights: Option<PathBuf>, backend: Backend) -> PyResult<Arc<LiftEngine>> {
    type Key = (PathBuf, PathBuf, String);
    static CACHE: Mutex<Vec<(Key, Arc<LiftEngine>)>> = Mutex::new(Vec::new());
    let key: Key = (robot_dir(robot), weights.unwrap_or_else(builtin_weights_dir), format!("{backend:?}"));
    if let Some((_, e)) = CACHE.lock().expect("lift cache").iter().find(|(k, _)| *k == key) {
        return Ok(e.clone());
    }
    let e = py
        .detach(|| -> anyhow::Result<LiftEngine> {
            let robot = RobotModel::load(&key.0, &PackageMap::from_env())?;
            let models = LiftModels::load_on(&key.1, &robot, backend)?;
            Ok(LiftEngine { robot, models })
        })
        .map_err(engine_err)?;
    let e = Arc::new(e);
    CACHE.lock().expect("lift cache").push((key, e.clone()));
    Ok(e)
}

/// Lifts one frame's 2D keypoints (your own detector's) to pose and joint angles, as
/// `robokeygen lift --mode single` does.
///
/// `keypoints_2d`: (K, 2) pixels in the order of `Estimator.keypoint_names`; `mask`: (K,)
/// bools, False for a keypoint not seen (its row is ignored); `intrinsics`: fx, fy, cx, cy or
/// a 3x3 matrix, with `image_size=(width, height)`, or six numbers fx, fy, cx, cy, width,
/// height; `frame_id`: kept for compatibility, no effect (a frame lifted on its own draws the
/// sampler's noise from its content, so it gets the line `robokeygen lift` writes for it
/// in any folder); `confidence`: (K,) numbers in [0, 1], a detector's
/// confidence per keypoint, which the pose fits weigh each keypoint by, as `estimate` weighs
/// its own detector's (None: every keypoint weighs 1).
#[pyfunction]
#[pyo3(signature = (keypoints_2d, intrinsics, mask = None, *, image_size = None, frame_id = 0, confidence = None, robot = None, weights = None, backend = "auto"))]
#[allow(clippy::too_many_arguments)]
fn lift(
    py: Python<'_>,
    keypoints_2d: &Bound<'_, PyAny>,
    intrinsics: &Bound<'_, PyAny>,
    mask: Option<&Bound<'_, PyAny>>,
    image_size: Option<(u32, u32)>,
    frame_id: u64,
    confidence: Option<&Bound<'_, PyAny>>,
    robot: Option<PathBuf>,
    weights: Option<PathBuf>,
    backend: &str,
) -> PyResult<Estimate> {
    let b = self::backend(backend)?;
    let (f, size) = parse_intrinsics(py, intrinsics)?;
    let (w, h) = match (size, image_size) {
        (Some(s), None) => s,
        (None, Some(s)) => s,
        (Some(a), Some(b)) if a == b => a,
        (Some(a), Some(b)) => return Err(PyValueError::new_err(format!("intrinsics say {}x{}; image_size says {}x{}", a.0, a.1, b.0, b.1))),
        (None, None) => {
            return Err(PyValueError::new_err(
                "lift: the image size is needed (the residual limit and the reach check are per image size): pass image_size=(width, height), or intrinsics as fx, fy, cx, cy, width, height",
            ))
        }
    };
    let k = self::intrinsics(f, w, h)?;
    let eng = lift_engine(py, robot, weights, b)?;
    let n = eng.robot.keypoints.len();
    let kps = float_array(py, keypoints_2d, "keypoints_2d", "a (K, 2) array of pixel coordinates")?;
    if kps.shape() != [n, 2] {
        return Err(PyValueError::new_err(format!("keypoints_2d: shape {:?}; expected ({n}, 2): one row per model point, in the order of Estimator.keypoint_names", kps.shape())));
    }
    let xy = float_values(&kps)?;
    let seen: Vec<bool> = match mask {
        None => vec![true; n],
        Some(m) => {
            let np = py.import("numpy")?;
            let m = np.call_method1("asarray", (m,))?.cast_into::<PyUntypedArray>()?;
            if !m.dtype().is_equiv_to(&numpy::dtype::<bool>(py)) || m.shape() != [n] {
                return Err(PyTypeError::new_err(format!("mask: dtype {}, shape {:?}; expected ({n},) bools, False where a keypoint was not seen", m.dtype().str()?, m.shape())));
            }
            m.cast::<PyArray1<bool>>()?.readonly().as_array().to_vec()
        }
    };
    let names = |i: usize| eng.robot.keypoints.points[i].names[0].clone();
    let mut uv = Vec::with_capacity(n);
    for i in 0..n {
        let p = DVec2::new(xy[2 * i], xy[2 * i + 1]);
        if seen[i] && !p.is_finite() {
            return Err(PyValueError::new_err(format!("keypoints_2d[{i}] ({}) = [{}, {}]: expected finite pixel coordinates (mark a keypoint not seen with mask)", names(i), p.x, p.y)));
        }
        uv.push(seen[i].then_some(p));
    }
    let confidence: Vec<f32> = match confidence {
        None => Vec::new(),
        Some(c) => {
            let arr = float_array(py, c, "confidence", "a (K,) array of confidences in [0, 1]")?;
            if arr.shape() != [n] {
                return Err(PyValueError::new_err(format!("confidence: shape {:?}; expected ({n},): one per model point, in the order of Estimator.keypoint_names", arr.shape())));
            }
            let v = float_values(&arr)?;
            if let Some(i) = v.iter().position(|c| !(0.0..=1.0).contains(c)) {
                return Err(PyValueError::new_err(format!("confidence[{i}] ({}) = {}: expected a number in [0, 1]", names(i), v[i])));
            }
            v.iter().map(|&c| c as f32).collect()
        }
    };
    let input = FrameInput { alt: Vec::new(), confidence, intrinsics: k, uv, id: frame_id, joints: None };
    Ok(py.detach(|| {
        let r = Lifter::new(&eng.robot, &eng.models, LiftOptions::default())
            .and_then(|l| l.lift(std::slice::from_ref(&input), &[None]).pop().expect("one result per frame"));
        Estimate::from_lift(&eng.robot, &r)
    }))
}

/// Every link's pose in the robot's base frame for joint angles `joints` (radians, the order
/// of `Estimator.joint_names`): a dict of link name to a 4x4 float64 transform, metres.
#[pyfunction]
#[pyo3(signature = (joints, robot = None))]
fn forward_kinematics<'py>(py: Python<'py>, joints: &Bound<'py, PyAny>, robot: Option<PathBuf>) -> PyResult<Bound<'py, PyDict>> {
    let robot = cached_robot(py, robot)?;
    let arr = float_array(py, joints, "joints", "a 1-D array of joint angles")?;
    let names = robot.chain.dof_names();
    if arr.shape() != [names.len()] {
        return Err(PyValueError::new_err(format!("joints: shape {:?}; expected ({},): one angle per joint {names:?}", arr.shape(), names.len())));
    }
    let q = float_values(&arr)?;
    if let Some(i) = q.iter().position(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!("joints[{i}] ({}) = {}: expected a finite angle", names[i], q[i])));
    }
    let links = robot.chain.fk(&q);
    let out = PyDict::new(py);
    for (name, t) in robot.chain.links.iter().zip(&links) {
        out.set_item(name, mat4(py, t))?;
    }
    Ok(out)
}

fn cached_robot(py: Python<'_>, robot: Option<PathBuf>) -> PyResult<Arc<RobotModel>> {
    static CACHE: Mutex<Vec<(PathBuf, Arc<RobotModel>)>> = Mutex::new(Vec::new());
    let dir = robot_dir(robot);
    if let Some((_, r)) = CACHE.lock().expect("robot cache").iter().find(|(d, _)| *d == dir) {
        return Ok(r.clone());
    }
    let r = Arc::new(py.detach(|| load_robot(Some(dir.clone())))?);
    CACHE.lock().expect("robot cache").push((dir, r.clone()));
    Ok(r)
}

/// Decodes a PNG or JPEG file to an (H, W, 3) uint8 RGB array with the decoder the CLI
/// uses (so that the pixels, and the answers, are the CLI's).
#[pyfunction]
fn read_image<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyArray3<u8>>> {
    let img = py.detach(|| robokeygen::util::read_rgb(&path)).map_err(engine_err)?;
    let (w, h) = img.dimensions();
    let a = numpy::ndarray::Array3::from_shape_vec((h as usize, w as usize, 3), img.into_raw()).expect("h x w x 3 bytes");
    Ok(a.into_pyarray(py))
}

#[pymodule]
#[pyo3(name = "robokeygen")]
fn robokeygen_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // what the binary's main does first: the CPU path's thread count and allocator, and a
    // quiet Vulkan loader on a headless machine (both set environment variables, so before
    // the engine starts threads)
    robokeygen::cpu::tune_process();
    robokeygen::gpu::device::quiet_headless_loader();
    m.add("Error", m.py().get_type::<Error>())?;
    m.add_class::<Estimator>()?;
    m.add_class::<Tracker>()?;
    m.add_class::<Estimate>()?;
    m.add_function(wrap_pyfunction!(lift, m)?)?;
    m.add_function(wrap_pyfunction!(forward_kinematics, m)?)?;
    m.add_function(wrap_pyfunction!(read_image, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
