//! `label`: ground-truth keypoints for a DREAM folder that has joints and a base pose per
//! frame but no keypoints (a real video converted by scripts/real-panda-dataset.py).

use super::RobotArgs;
use anyhow::{bail, Result};
use robokeygen::data::dream::LengthUnit;
use robokeygen::data::label::label_dataset;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct LabelArgs {
    /// The DREAM folder, labelled in place (each frame file written atomically).
    pub dataset: PathBuf,
    /// Length unit of the folder's `location` fields.
    #[arg(long, default_value = "m")]
    pub units: LengthUnit,
    /// Also draw each frame's arm at its pose and joints into `NNNNNN.mask.png` (the truth
    /// `robokeygen segment` scores masks against), on the GPU or lavapipe.
    #[arg(long)]
    pub masks: bool,
    #[command(flatten)]
    pub robot: RobotArgs,
}

pub fn label(a: LabelArgs) -> Result<()> {
    let robot = a.robot.load()?;
    let renderer = if a.masks { Some(robokeygen::render::Renderer::new(&robot)?) } else { None };
    let st = label_dataset(&robot, &a.dataset, a.units, renderer.as_ref())?;
    for (name, e) in &st.failed {
        outln!("label: {name}: {e}");
    }
    outln!("label: {} frames, {} labelled ({} with a model point outside the image), {} failed", st.frames, st.frames - st.failed.len(), st.cut, st.failed.len());
    if st.frames > 0 && st.failed.len() == st.frames {
        bail!("{}: no frame could be labelled", a.dataset.display());
    }
    Ok(())
}
