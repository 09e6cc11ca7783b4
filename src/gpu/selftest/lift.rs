//! The lifter on the GPU backend gives the CPU backend's answers: same weights, same seeds,
//! a few sampled views with small K and few steps.

use super::{Check, Size};
use crate::data::synth::{sample_view, CameraRig};
use crate::lift::{builtin_weights_dir, Backend, FrameInput, LiftModels, LiftOptions, Lifter, Mode, TrackState};
use crate::robot::{PackageMap, RobotModel};
use anyhow::{bail, Result};
use rand::SeedableRng;

pub fn all(size: Size) -> Result<Vec<Check>> {
    Ok(vec![backends_agree(size)?])
}

/// Single-frame and online (from the CPU's first answers) on both backends; errors: the
/// candidates' spread and the metric keypoints' largest distance, metres.
pub fn backends_agree(size: Size) -> Result<Check> {
    let mut c = Check::new("lifter, GPU backend against CPU backend");
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default())?;
    let cpu = LiftModels::load_on(&builtin_weights_dir(), &robot, Backend::Cpu)?;
    let gpu = LiftModels::load_on(&builtin_weights_dir(), &robot, Backend::Gpu)?;
    c.require("backends", gpu.gpu.is_some() && gpu.gpu_angles.is_some() && cpu.gpu.is_none() && cpu.gpu_angles.is_none(), || "the GPU models did not load onto the device, or the CPU ones did".into());
    let rig = CameraRig::from_camera_arg("azure93")?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(31);
    let (n, k, steps) = match size {
        Size::Full => (3, 4, 6),
        Size::Quick => (2, 3, 3),
    };
    let frames: Vec<FrameInput> = (0..n)
        .map(|i| {
            let v = sample_view(&robot, &rig, &mut rng)?;
            Ok(FrameInput { alt: Vec::new(), confidence: Vec::new(), intrinsics: v.intrinsics, uv: v.uv.iter().map(|p| Some(*p)).collect(), id: i, joints: None })
        })
        .collect::<Result<_>>()?;
    for mode in [Mode::Single, Mode::Online] {
        let opts = LiftOptions { mode, k, steps, ..Default::default() };
        let (lc, lg) = (Lifter::new(&robot, &cpu, opts.clone())?, Lifter::new(&robot, &gpu, opts)?);
        let none: Vec<Option<TrackState>> = vec![None; frames.len()];
        let first = lc.lift(&frames, &none);
        let prev: Vec<Option<TrackState>> = match mode {
            Mode::Single => none,
            Mode::Online => first.iter().map(|r| r.as_ref().ok().map(|l| l.state())).collect(),
        };
        for (i, (a, b)) in lc.lift(&frames, &prev).into_iter().zip(lg.lift(&frames, &prev)).enumerate() {
            let (a, b) = match (a, b) {
                (Ok(a), Ok(b)) => (a, b),
                (a, b) => bail!("{mode:?} frame {i}: cpu {:?}, gpu {:?}", a.err().map(|e| format!("{e:#}")), b.err().map(|e| format!("{e:#}"))),
            };
            c.case(format!("{mode:?} frame {i} spread (m)"), (a.spread_m - b.spread_m).abs(), 1e-4);
            let d = a.metric_cam.iter().zip(&b.metric_cam).map(|(p, q)| (*p - *q).length()).fold(0.0, f64::max);
            c.case(format!("{mode:?} frame {i} keypoints (m)"), d, 1e-4);
        }
    }
    Ok(c)
}
