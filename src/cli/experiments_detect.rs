//! `experiments detect`: the detector on rendered test sets (fresh seeds, never trained on)
//! at three cameras, single-frame and online: pixel error, PCK and frames per second.

use super::synth_rgb::{synth, SynthArgs};
use super::{command_line, RobotArgs};
use anyhow::Result;
use robokeygen::data::dream::LengthUnit;
use robokeygen::detect::run::{detect_dataset, DetectMode, DetectRun};
use robokeygen::detect::Detector;
use robokeygen::eval::keypoints2d::{evaluate_2d, Eval2d};
use robokeygen::lift::{builtin_weights_dir, Backend};
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct DetectExpArgs {
    #[arg(long, default_value = "docs/results-detect.md")]
    pub out: PathBuf,
    #[command(flatten)]
    pub sets: RgbTestSets,
    #[arg(long)]
    pub weights: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: Backend,
    #[command(flatten)]
    pub robot: RobotArgs,
}

/// The rendered test sets of `experiments detect` and `experiments estimate`.
#[derive(clap::Args, Debug)]
pub struct RgbTestSets {
    /// Frames per camera (rendered once, then reused).
    #[arg(long, default_value_t = 300)]
    pub frames: usize,
    #[arg(long, default_value_t = 10)]
    pub seq_len: usize,
    #[arg(long, value_delimiter = ',', default_value = "xbox62,rs70,azure93")]
    pub cameras: Vec<String>,
    /// Test sets render here as test-CAMERA (seed 7100 + index + 1), outputs beside them.
    #[arg(long, default_value = "runs/det")]
    pub work_dir: PathBuf,
    /// How the sets' sequences keep their scenes (`synth --scene`); sets rendered before
    /// the option existed are `frame`.
    #[arg(long, value_enum, default_value = "sequence")]
    pub scene: robokeygen::render::randomise::SceneMode,
}

impl RgbTestSets {
    /// The sets' render command and seeds, for a report's header.
    pub fn describe(&self) -> String {
        let seeds: Vec<String> = self.cameras.iter().enumerate().map(|(i, c)| format!("{c} {}", test_seed(i))).collect();
        let scene = match self.scene {
            robokeygen::render::randomise::SceneMode::Sequence => "sequence",
            robokeygen::render::randomise::SceneMode::Frame => "frame",
        };
        format!("`robokeygen synth --camera CAM --frames {} --seq-len {} --scene {scene} --seed S` (seeds {})", self.frames, self.seq_len, seeds.join(", "))
    }

    /// Each camera with its set, rendered when missing.
    pub fn each(&self, robot: &RobotArgs) -> Result<Vec<(String, PathBuf)>> {
        self.cameras.iter().enumerate().map(|(i, c)| Ok((c.clone(), ensure_rgb_test_set(&self.work_dir, c, i, self.frames, self.seq_len, self.scene, robot)?))).collect()
    }
}

/// The render seed of the i-th camera's test set (the training crops use seed 500).
pub fn test_seed(i: usize) -> u64 {
    7101 + i as u64
}

/// Renders (or finds complete) the i-th camera's test set under `work_dir/test-CAMERA`.
#[allow(clippy::too_many_arguments)]
pub fn ensure_rgb_test_set(work_dir: &std::path::Path, camera: &str, i: usize, frames: usize, seq_len: usize, scene: robokeygen::render::randomise::SceneMode, robot: &RobotArgs) -> Result<PathBuf> {
    let out = work_dir.join(format!("test-{camera}"));
    // resume: a set already rendered with these settings is reused
    synth(SynthArgs { scene, resume: true, ..SynthArgs::new(camera, frames, seq_len, test_seed(i), out.clone(), robot) })?;
    Ok(out)
}

pub fn run(a: DetectExpArgs) -> Result<()> {
    let robot = a.robot.load()?;
    let weights = a.weights.clone().unwrap_or_else(builtin_weights_dir);
    let det = Detector::load(&weights, &robot, a.backend)?;
    let mut md = String::new();
    writeln!(md, "# The keypoint detector on rendered test sets\n")?;
    writeln!(
        md,
        "Measured by `{}` (release build); do not edit by hand. Network: input {} px, {:.3} GFLOP per pass, on {} ({} CPU threads). \
         Test sets: {}, fresh renders the detector never saw. \
         Errors are in pixels per 640 px of image width, over all {} keypoints (occluded ones included); PCK counts misses as failures.\n",
        command_line(),
        det.arch().input,
        det.flops() as f64 / 1e9,
        det.backend_name(),
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        a.sets.describe(),
        robot.keypoints.len()
    )?;
    writeln!(md, "| camera | mode | median px | mean px | PCK@2 | PCK@5 | PCK@10 | misses | passes/frame | frames/s | median visible px |\n|---|---|---|---|---|---|---|---|---|---|---|")?;
    let mut json = Vec::new();
    let mut per_kp = String::new();
    for (cam, data) in a.sets.each(&a.robot)? {
        for (mode, name) in [(DetectMode::Single, "single"), (DetectMode::Online, "online")] {
            let out = a.sets.work_dir.join(format!("detect-{cam}-{name}.jsonl"));
            let run = DetectRun { dataset: &data, out: &out, mode, dream_out: Some(&a.sets.work_dir.join(format!("detected-{cam}-{name}"))), units: LengthUnit::M, output: Default::default() };
            let st = detect_dataset(&robot, &det, &run, || {})?;
            let e: Eval2d = evaluate_2d(&robot, &data, &out, LengthUnit::M)?;
            let r = &e.all;
            writeln!(
                md,
                "| {cam} | {name} | {:.2} | {:.2} | {:.1} | {:.1} | {:.1} | {} | {:.2} | {:.1} | {:.2} |",
                r.median_px, r.mean_px, r.pck[0], r.pck[1], r.pck[2], r.misses, st.passes, st.frames as f64 / st.wall_s.max(1e-9), e.visible.median_px
            )?;
            eprintln!("experiments detect: {cam} {name}: median {:.2} px, PCK@5 {:.1}", r.median_px, r.pck[1]);
            if name == "online" {
                writeln!(per_kp, "\n### {cam}, online\n\n{}", e.markdown())?;
            }
            json.push(serde_json::json!({"camera": cam, "mode": name, "eval": e, "passes": st.passes, "frames_per_s": st.frames as f64 / st.wall_s.max(1e-9), "mean_ms": st.mean_ms}));
        }
    }
    writeln!(md, "\n## Speed (`robokeygen bench detect --backend cpu|gpu`)\n")?;
    for backend in [Backend::Cpu, Backend::Gpu] {
        let other = if backend == a.backend { None } else { Some(Detector::load(&weights, &robot, backend)) };
        let d = match &other {
            None => &det,
            Some(Ok(d)) => d,
            Some(Err(e)) => {
                writeln!(md, "{backend:?}: not measured ({e:#})\n")?;
                continue;
            }
        };
        writeln!(md, "{}:\n\n{}", d.backend_name(), robokeygen::detect::bench::bench_table(&robokeygen::detect::bench::bench_detect(d, &[1, 16], 5)?))?;
    }
    writeln!(md, "\nTargets (issue 6): median <= 2.5 px and PCK@5 >= 90 online; online better than single-frame; at most 3 GFLOPs per frame.\n")?;
    writeln!(md, "## Per keypoint{per_kp}")?;
    robokeygen::util::write_atomic(&a.out, md.as_bytes())?;
    let mut text = serde_json::to_string(&serde_json::json!({"command": command_line(), "rows": json}))?;
    text.push('\n');
    robokeygen::util::write_atomic(&a.out.with_extension("json"), text.as_bytes())?;
    outln!("experiments detect -> {}", a.out.display());
    Ok(())
}
