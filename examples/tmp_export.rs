use robokeygen::robot::*;
use robokeygen::data::synth::*;
use robokeygen::nn::weights::*;
use robokeygen::nn::score::ScoreNetConfig;
use rand::SeedableRng;
fn main() {
    let robot = RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(2u64.wrapping_add(17));
    let (mean, std) = robokeygen::train::batch::point_stats(&robot, &CameraRig::default(), 20_000, &mut rng).unwrap();
    let cfg = LiftConfig { kind: "lift".into(), points: robot.keypoints.points.iter().map(|p| p.names.clone()).collect(),
        arch: ScoreNetConfig { points: 17, hidden: 512, time_dim: 128, blocks: 2, groups: 32, dropout: 0.0 },
        norm_mean: mean, norm_std: std, schedule: Default::default(), training: Default::default() };
    let out = std::path::Path::new("/tmp/wck");
    std::fs::create_dir_all(out).unwrap();
    write_config(&out.join("lift.json"), &cfg).unwrap();
    std::fs::copy("runs/train/lift.ema.safetensors", out.join("lift.safetensors")).unwrap();
    std::fs::copy("weights/panda/angles.json", out.join("angles.json")).unwrap();
    std::fs::copy("weights/panda/angles.safetensors", out.join("angles.safetensors")).unwrap();
}
