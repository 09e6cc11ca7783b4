//! Half-precision weight files (weights::half, `robokeygen weights half`): F32 tensors
//! stored as F16 load back as F32 equal to the F16-rounded values; what F16 cannot hold is
//! refused naming the file and the tensor; the shipped files have the precision measured
//! for them.

use candle_core::{DType, Device, Tensor};
use robokeygen::weights::half::write_half;
use robokeygen::weights::read_safetensors;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("robokeygen-test-half-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn save(path: &Path, tensors: &[(&str, Tensor)]) {
    let m: HashMap<String, Tensor> = tensors.iter().map(|(n, t)| (n.to_string(), t.clone())).collect();
    candle_core::safetensors::save(&m, path).unwrap();
}

fn raw_dtypes(path: &Path) -> Vec<DType> {
    candle_core::safetensors::load(path, &Device::Cpu).unwrap().values().map(|t| t.dtype()).collect()
}

#[test]
fn half_file_loads_as_the_rounded_f32_values() {
    let d = scratch("round");
    let (input, output) = (d.join("w.safetensors"), d.join("w16.safetensors"));
    let w: Vec<f32> = (0..1000).map(|i| ((i as f32) * 0.7361).sin() * 3.0 + 1e-7 * i as f32).collect();
    save(&input, &[("a.weight", Tensor::from_vec(w.clone(), (10, 100), &Device::Cpu).unwrap()), ("a.bias", Tensor::new(&[1.0f32, -65504.0, 0.0], &Device::Cpu).unwrap())]);
    let r = write_half(&input, &output).unwrap();
    assert_eq!(r.tensors, 2);
    assert!(r.bytes_out * 10 < r.bytes_in * 6, "{} -> {} bytes", r.bytes_in, r.bytes_out);
    assert!(r.max_rel_err > 0.0 && r.max_rel_err <= 4.9e-4, "max rel rounding error {}", r.max_rel_err);
    assert_eq!(raw_dtypes(&output), vec![DType::F16; 2]);
    let back = read_safetensors(&output).unwrap();
    let a = &back["a.weight"];
    assert_eq!((a.dtype(), a.dims()), (DType::F32, &[10usize, 100][..]));
    let want: Vec<f32> = w.iter().map(|v| half_round(*v)).collect();
    assert_eq!(a.flatten_all().unwrap().to_vec1::<f32>().unwrap(), want);
    assert_eq!(back["a.bias"].to_vec1::<f32>().unwrap(), vec![1.0, -65504.0, 0.0]);
    // converting again changes nothing
    let again = d.join("w16b.safetensors");
    let r2 = write_half(&output, &again).unwrap();
    assert_eq!((r2.max_abs_err, std::fs::read(&again).unwrap()), (0.0, std::fs::read(&output).unwrap()));
}

/// f32 -> f16 -> f32 through candle (the rounding the file stores).
fn half_round(v: f32) -> f32 {
    Tensor::new(&[v], &Device::Cpu).unwrap().to_dtype(DType::F16).unwrap().to_dtype(DType::F32).unwrap().to_vec1::<f32>().unwrap()[0]
}

#[test]
fn what_f16_cannot_hold_is_refused_naming_the_tensor() {
    let d = scratch("refuse");
    let input = d.join("big.safetensors");
    save(&input, &[("ok", Tensor::new(&[1.0f32], &Device::Cpu).unwrap()), ("norm.running_var", Tensor::new(&[1.0f32, 70000.0], &Device::Cpu).unwrap())]);
    let e = format!("{:#}", write_half(&input, &d.join("out.safetensors")).unwrap_err());
    assert!(e.contains("big.safetensors") && e.contains("norm.running_var") && e.contains("70000") && e.contains("65504"), "{e}");
    assert!(!d.join("out.safetensors").exists());
    save(&input, &[("steps", Tensor::new(&[3i64], &Device::Cpu).unwrap())]);
    let e = format!("{:#}", write_half(&input, &d.join("out.safetensors")).unwrap_err());
    assert!(e.contains("steps") && e.contains("I64") && e.contains("expected F32 or F16"), "{e}");
    let e = format!("{:#}", write_half(&d.join("none.safetensors"), &d.join("out.safetensors")).unwrap_err());
    assert!(e.contains("none.safetensors") && e.contains("cannot read"), "{e}");
}

/// Which shipped files are F16 is measured, not assumed (docs/device-check.md): the score and
/// angle networks stay F32, since F16 moved AUCs of docs/results.md by up to 2.4 (the rows
/// with the 7 DREAM keypoints); the detector on MoveNet features is F16 (validation median
/// within 0.1 px, docs/design-detect.md), and so is the compact detector, kept for
/// comparison since it was replaced (F16 moved its online median by up to 0.43 px,
/// docs/device-check.md). The regression baseline (F16 in its tables, AUC within 0.03) is
/// no longer tracked: the experiments retrain it when missing.
#[test]
fn shipped_weights_have_their_measured_precision() {
    let w = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights");
    for (file, dtype) in [("panda/lift.safetensors", DType::F32), ("panda/angles.safetensors", DType::F32), ("panda/detector.safetensors", DType::F16), ("panda-compact/detector.safetensors", DType::F16)] {
        let got = raw_dtypes(&w.join(file));
        assert!(!got.is_empty() && got.iter().all(|d| *d == dtype), "weights/{file}: dtypes {got:?}, expected all {dtype:?}");
    }
}

#[test]
fn weights_half_command_reports_the_conversion() {
    let d = scratch("cli");
    let input = d.join("w.safetensors");
    save(&input, &[("w", Tensor::new(&[0.1f32, 0.2, 0.3], &Device::Cpu).unwrap())]);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen")).args(["weights", "half"]).arg(&input).arg(&input).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && text.contains("1 tensors") && text.contains("max rel"), "{text}{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(raw_dtypes(&input), vec![DType::F16]);
}
