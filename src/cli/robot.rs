//! `robot init`: robot.json for a URDF, its keypoints chosen by measure
//! (`render::keypoint_choice`), with a report of what was chosen and why.

use anyhow::{bail, Context, Result};
use robokeygen::render::keypoint_choice::{assess_points, choose_keypoints, ChoiceOptions, KeypointChoice};
use robokeygen::robot::{Chain, JointKind, RobotModel};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(clap::Subcommand, Debug)]
pub enum Robot {
    /// Choose a URDF's keypoints and write OUT/robot.json: an off-axis point for each
    /// revolute joint and the link origins on the chain, each measured for visibility and
    /// for look-alikes under the symmetries of its link's mesh; prints what and why.
    Init(InitArgs),
}

#[derive(clap::Args, Debug)]
pub struct InitArgs {
    pub urdf: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
    /// Resolve package://NAME/... as DIR/... (repeatable); ROS_PACKAGE_PATH is searched too.
    #[arg(long = "package", value_name = "NAME=DIR")]
    pub packages: Vec<String>,
    /// Also write the report (the points, why each, and with --compare the other set) here.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// A robot directory whose hand-made keypoints are measured the same way, for the report.
    #[arg(long)]
    pub compare: Option<PathBuf>,
    /// View directions per joint configuration that visibility is averaged over.
    #[arg(long, default_value_t = 48)]
    pub views: usize,
}

pub fn run(r: Robot) -> Result<()> {
    match r {
        Robot::Init(a) => init(a),
    }
}

/// The URDF's problems that keypoints cannot get around, named with the joint.
fn check_chain(chain: &Chain, urdf: &Path) -> Result<()> {
    let f = urdf.display();
    for j in &chain.joints {
        if matches!(j.kind, JointKind::Revolute | JointKind::Prismatic) && j.mimic.is_none() && !(j.upper > j.lower) {
            bail!("{f}: joint {:?} ({:?}) has no range (lower {} = upper {}): expected a <limit lower=\"..\" upper=\"..\"/> with lower < upper", j.name, j.kind, j.lower, j.upper);
        }
    }
    if !chain.joints.iter().any(|j| matches!(j.kind, JointKind::Revolute | JointKind::Continuous) && j.mimic.is_none()) {
        bail!("{f}: no revolute or continuous joint: expected an arm (a chain of revolute joints from the root {:?})", chain.links[chain.root]);
    }
    Ok(())
}

fn fmt3(v: glam::DVec3) -> String {
    format!("[{:.4}, {:.4}, {:.4}]", v.x, v.y, v.z)
}

fn round4(v: glam::DVec3) -> [f64; 3] {
    [v.x, v.y, v.z].map(|c| (c * 1e4).round() / 1e4)
}

/// robot.json for `choice`: the lifting points first (kpNN), then the metric origins, each
/// the alias of the lifting point where it sits.
fn robot_file(chain: &Chain, choice: &KeypointChoice, urdf_rel: &str) -> serde_json::Value {
    let mut kp_of = std::collections::HashMap::new();
    let lifting: Vec<serde_json::Value> = choice
        .lifting
        .iter()
        .map(|p| {
            if let Some(m) = &p.same_as {
                kp_of.insert(m.clone(), p.name.clone());
            }
            let mut v = serde_json::json!({"name": p.name, "link": chain.links[p.link], "offset": round4(p.offset)});
            if let Some(t) = p.twin {
                v["twin"] = serde_json::json!(round4(t));
            }
            v
        })
        .collect();
    let metric: Vec<serde_json::Value> = choice
        .metric
        .iter()
        .map(|m| {
            let own = m.same_as.as_ref().unwrap_or(&m.name);
            let mut v = serde_json::json!({"name": m.name, "link": chain.links[m.link]});
            if let Some(kp) = kp_of.get(own) {
                v["same_as"] = serde_json::json!(kp);
            }
            v
        })
        .collect();
    serde_json::json!({"urdf": urdf_rel, "lifting": lifting, "metric": metric})
}

/// `path` relative to `from` when both are under one root, else absolute.
fn relative(path: &Path, from: &Path) -> Result<String> {
    let p = std::fs::canonicalize(path).with_context(|| format!("{}: cannot resolve", path.display()))?;
    let f = std::fs::canonicalize(from).with_context(|| format!("{}: cannot resolve", from.display()))?;
    let (pc, fc): (Vec<_>, Vec<_>) = (p.components().collect(), f.components().collect());
    let common = pc.iter().zip(&fc).take_while(|(a, b)| a == b).count();
    let mut out = PathBuf::new();
    for _ in common..fc.len() {
        out.push("..");
    }
    for c in &pc[common..] {
        out.push(c);
    }
    Ok(out.to_string_lossy().replace('\\', "/"))
}

pub fn init(a: InitArgs) -> Result<()> {
    let map = super::package_map(&a.packages)?;
    let chain = Chain::from_urdf_file(&a.urdf, &map)?;
    check_chain(&chain, &a.urdf)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("{}: cannot create", a.out.display()))?;
    let bare = RobotModel::bare(&a.out, chain.clone());
    let geo = robokeygen::render::geometry::RobotGeometry::load(&bare)?;
    let opts = ChoiceOptions { views: a.views.max(1), ..ChoiceOptions::default() };
    let choice = choose_keypoints(&chain, &geo, &opts);
    let file = robot_file(&chain, &choice, &relative(&a.urdf, &a.out)?);
    let path = a.out.join("robot.json");
    robokeygen::util::write_atomic(&path, (serde_json::to_string_pretty(&file)? + "\n").as_bytes())?;
    // what was written must load as every command loads a robot
    let robot = RobotModel::load(&a.out, &map).with_context(|| format!("{}: the written file does not load", path.display()))?;
    let mut md = String::new();
    writeln!(md, "# Keypoints of {} chosen by `robot init`\n", chain.name)?;
    let compare = a.compare.as_ref().map_or(String::new(), |c| format!(" --compare {}", c.display()));
    let report = a.report.as_ref().map_or(String::new(), |r| format!(" --report {}", r.display()));
    let packages: String = a.packages.iter().map(|p| format!(" --package {p}")).collect();
    writeln!(md, "Written by `robokeygen robot init {}{packages} --out {}{compare}{report}`; visibility over {} joint configurations x {} view directions at {} m.\n", a.urdf.display(), a.out.display(), opts.configurations, opts.views, opts.distance)?;
    writeln!(md, "{} lifting keypoints, {} metric keypoints; the networks estimate {} joints: {}.\n", robot.keypoints.lifting.len(), robot.keypoints.metric.len(), robot.dof(), robot.chain.dof_names().join(", "))?;
    writeln!(md, "| point | link | offset (m) | visible % | off the axis mm | twin | why |\n|---|---|---|---|---|---|---|")?;
    for p in &choice.lifting {
        writeln!(md, "| {} | {} | {} | {:.0} | {:.0} | {} | {} |", p.name, chain.links[p.link], fmt3(p.offset), 100.0 * p.visibility, p.lever * 1e3, p.twin.map_or("-".into(), fmt3), p.why)?;
    }
    writeln!(md, "\nMetric keypoints (ADD): {}.\n", choice.metric.iter().map(|m| m.name.as_str()).collect::<Vec<_>>().join(", "))?;
    for n in &choice.notes {
        writeln!(md, "- {n}")?;
    }
    if let Some(dir) = &a.compare {
        let other = RobotModel::load(dir, &map)?;
        // its lifting points on this URDF's links (the same names)
        let mine: Vec<(usize, glam::DVec3)> = other
            .keypoints
            .lifting
            .iter()
            .map(|&i| {
                let p = &other.keypoints.points[i];
                Ok((chain.link_index(&other.chain.links[p.link]).context("the compared robot's links are not this URDF's")?, p.offset))
            })
            .collect::<Result<_>>()?;
        let seen = assess_points(&chain, &geo, &mine, &opts);
        writeln!(md, "\n## The set in {}, measured the same way\n\n| point | link | offset (m) | visible % | off its joint's axis mm | look-alike found | its twin in robot.json |\n|---|---|---|---|---|---|---|", dir.display())?;
        for ((&i, (l, p)), s) in other.keypoints.lifting.iter().zip(&mine).zip(&seen) {
            let mp = &other.keypoints.points[i];
            writeln!(
                md,
                "| {} | {} | {} | {:.0} | {} | {} | {} |",
                mp.names[0],
                chain.links[*l],
                fmt3(*p),
                100.0 * s.visibility,
                s.lever.map_or("-".into(), |v| format!("{:.0}", v * 1e3)),
                s.twin.map_or("-".into(), |(n, q)| format!("{} under {n}", fmt3(q))),
                mp.twin.map_or("-".into(), fmt3)
            )?;
        }
    }
    print!("{md}");
    // the report before the stderr line that names robot.json, when both go to one file
    std::io::Write::flush(&mut std::io::stdout())?;
    if let Some(r) = &a.report {
        robokeygen::util::write_atomic(r, md.as_bytes())?;
    }
    eprintln!("robot init: -> {}", path.display());
    Ok(())
}
