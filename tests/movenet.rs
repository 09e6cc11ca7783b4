//! The converted MoveNet Lightning features (weights/movenet/, scripts/fetch-movenet.sh)
//! against the original TF.js graph: tests/fixtures/movenet-reference.json holds what
//! TF.js computed at three nodes (the stem, the deepest MobileNetV2 block, the cut) for
//! the fixed test image, as a strided sample with mean and RMS.

use robokeygen::nn::convnet::{reference_image, ConvNet};
use std::path::Path;

fn load() -> ConvNet {
    ConvNet::load(Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/movenet").as_path(), "movenet-lightning-features").unwrap()
}

#[test]
fn converted_movenet_matches_tfjs() {
    let net = load();
    let reference: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/movenet-reference.json")).unwrap()).unwrap();
    let (h, w) = (net.cfg.input.height, net.cfg.input.width);
    assert_eq!((h, w), (192, 192));
    let x = net.normalise(&reference_image(192), 1).unwrap();
    let values = net.forward_all(x);
    let outputs = reference["outputs"].as_object().unwrap();
    assert_eq!(outputs.len(), 3);
    for (node, r) in outputs {
        let layer = net.cfg.node_names.iter().position(|n| n == node).unwrap_or_else(|| panic!("{node} is not a layer of the converted network"));
        let v = &values[layer + 1];
        let shape: Vec<usize> = r["shape"].as_array().unwrap().iter().map(|d| d.as_u64().unwrap() as usize).collect();
        assert_eq!(vec![v.n, v.h, v.w, v.c], shape, "{node}");
        let rms = r["rms"].as_f64().unwrap() as f32;
        let stride = r["stride"].as_u64().unwrap() as usize;
        let mut worst = 0f32;
        for (i, s) in r["sample"].as_array().unwrap().iter().enumerate() {
            worst = worst.max((v.data[i * stride] - s.as_f64().unwrap() as f32).abs());
        }
        eprintln!("{node}: worst sampled difference {worst:.2e}, rms {rms:.4}");
        // f32 sums in another order through up to 80 layers: far below the values' scale
        assert!(worst <= 1e-3 * rms, "{node}: worst sampled difference {worst}, rms {rms}");
        let ours = (v.data.iter().map(|a| a * a).sum::<f32>() / v.data.len() as f32).sqrt();
        assert!((ours - rms).abs() <= 1e-4 * rms, "{node}: rms {ours} against {rms}");
    }
}

/// A layer reading a value not yet computed, or a weight of the wrong size, is an error
/// naming it (weight files are input).
#[test]
fn a_broken_graph_is_an_error() {
    let net = load();
    let mut cfg = net.cfg.clone();
    if let robokeygen::nn::convnet::Layer::Add { a, .. } = cfg.layers.iter_mut().find(|l| matches!(l, robokeygen::nn::convnet::Layer::Add { .. })).unwrap() {
        *a = 10_000;
    }
    let e = ConvNet::new(cfg, net.weights.clone(), "test.json").unwrap_err().to_string();
    assert!(e.contains("test.json") && e.contains("value 10000"), "{e}");
    let mut weights = net.weights.clone();
    weights.get_mut("l0.w").unwrap().pop();
    let e = ConvNet::new(net.cfg.clone(), weights, "test.json").unwrap_err().to_string();
    assert!(e.contains("\"l0.w\"") && e.contains("expected"), "{e}");
}

