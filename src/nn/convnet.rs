//! A small graph of NHWC convolution ops, the form pretrained image networks arrive in
//! (MoveNet's MobileNetV2 + FPN from TF.js, converted by [`crate::import::tfjs`]):
//! convolutions, depthwise convolutions, adds and 2x bilinear up-sampling, each with its
//! activation fused. This file is the plain CPU reference (direct loops, gemm for the 1x1
//! and im2col products); fast passes and WGSL kernels are checked against it. The loops run
//! one image per task on rayon's pool: each output is the same sum in the same order as on
//! one thread, so the results do not depend on the thread count.
//!
//! Values are numbered: value 0 is the normalised input, layer i writes value i + 1.
//!
//! Weight layouts (safetensors, F16 or F32):
//! - conv `w`: (O, KH, KW, I), so an im2col row (KH, KW, I) dots a weight row; `b`: (O).
//! - depthwise `w`: (KH, KW, C); `b`: (C) when present.

use anyhow::{bail, Context, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

/// TF's padding modes: `Same` pads so that out = ceil(in / stride), the odd pixel at the
/// bottom and right; `Valid` pads nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Pad {
    Same,
    Valid,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Act {
    None,
    Relu,
    Relu6,
}

impl Act {
    fn apply(self, x: f32) -> f32 {
        match self {
            Act::None => x,
            Act::Relu => x.max(0.0),
            Act::Relu6 => x.clamp(0.0, 6.0),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "lowercase")]
pub enum Layer {
    Conv { input: usize, k: usize, stride: usize, pad: Pad, act: Act, cin: usize, cout: usize, name: String },
    Depthwise { input: usize, k: usize, stride: usize, pad: Pad, act: Act, channels: usize, bias: bool, name: String },
    Add { a: usize, b: usize },
    /// Bilinear up-sampling by 2 with half-pixel centres (TF's `ResizeBilinear`,
    /// `half_pixel_centers`, not `align_corners`).
    Upsample2 { input: usize },
}

/// What the network expects and how a raw RGB pixel (0..255) is normalised:
/// x = pixel * scale[c] + offset[c].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputSpec {
    pub height: usize,
    pub width: usize,
    pub scale: [f32; 3],
    pub offset: [f32; 3],
}

/// The graph as its JSON config holds it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConvNetConfig {
    pub kind: String,
    pub input: InputSpec,
    pub layers: Vec<Layer>,
    /// For each layer, the source graph's node it computes (checks against the original).
    #[serde(default)]
    pub node_names: Vec<String>,
    /// Where the weights came from (package, file, cut), for the record.
    pub source: serde_json::Value,
}

impl ConvNetConfig {
    /// (height, width, channels) of every value for an `h` x `w` RGB input (value 0 is
    /// the input), for a graph whose layers read earlier values ([`ConvNet::new`] checks).
    pub fn shapes(&self, h: usize, w: usize) -> Vec<(usize, usize, usize)> {
        value_shapes(&self.layers, h, w)
    }

    /// A small graph with every layer type, both paddings and both strides, for 3-channel
    /// inputs whose sides are multiples of 4 (the gradient check and the GPU parity check).
    pub fn example() -> ConvNetConfig {
        let conv = |input, k, stride, pad, act, cin, cout, name: &str| Layer::Conv { input, k, stride, pad, act, cin, cout, name: name.into() };
        let dw = |input, k, stride, act, channels, bias, name: &str| Layer::Depthwise { input, k, stride, pad: Pad::Same, act, channels, bias, name: name.into() };
        ConvNetConfig {
            kind: "convnet".into(),
            input: InputSpec { height: 8, width: 8, scale: [1.0; 3], offset: [0.0; 3] },
            layers: vec![
                conv(0, 3, 2, Pad::Same, Act::Relu6, 3, 6, "l0"), // value 1: H/2
                dw(1, 3, 1, Act::Relu6, 6, true, "l1"),           // 2
                conv(2, 1, 1, Pad::Valid, Act::None, 6, 6, "l2"), // 3
                Layer::Add { a: 1, b: 3 },                        // 4
                dw(4, 3, 2, Act::Relu, 6, false, "l4"),           // 5: H/4
                conv(5, 1, 1, Pad::Valid, Act::Relu, 6, 4, "l5"), // 6
                Layer::Upsample2 { input: 6 },                    // 7: H/2
                conv(4, 1, 1, Pad::Valid, Act::Relu6, 6, 4, "l7"), // 8
                Layer::Add { a: 7, b: 8 },                        // 9
                conv(9, 3, 1, Pad::Same, Act::None, 4, 5, "l9"),  // 10
            ],
            node_names: Vec::new(),
            source: serde_json::Value::Null,
        }
    }
}

/// An NHWC activation: `data[((n * h + y) * w + x) * c + ch]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Nhwc {
    pub n: usize,
    pub h: usize,
    pub w: usize,
    pub c: usize,
    pub data: Vec<f32>,
}

impl Nhwc {
    pub fn zeros(n: usize, h: usize, w: usize, c: usize) -> Nhwc {
        Nhwc { n, h, w, c, data: vec![0.0; n * h * w * c] }
    }
    pub fn pixels(&self) -> usize {
        self.n * self.h * self.w
    }
    /// Elements of one image.
    pub fn image_len(&self) -> usize {
        self.h * self.w * self.c
    }
}

/// Elements per task of the element-wise passes on rayon's pool.
pub const CHUNK: usize = 1 << 14;

/// `a += b`, element-wise, on rayon's pool.
pub fn add_assign(a: &mut [f32], b: &[f32]) {
    a.par_chunks_mut(CHUNK).zip(b.par_chunks(CHUNK)).for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(a, b)| *a += b));
}

/// The graph with its weights as f32.
#[derive(Debug, Clone)]
pub struct ConvNet {
    pub cfg: ConvNetConfig,
    pub weights: HashMap<String, Vec<f32>>,
}

/// [`ConvNetConfig::shapes`] of a list of layers (also a graph being built).
pub fn value_shapes(layers: &[Layer], h: usize, w: usize) -> Vec<(usize, usize, usize)> {
    let mut shapes = vec![(h, w, 3)];
    for l in layers {
        let s = match l {
            Layer::Conv { input, k, stride, pad, cout: c, .. } | Layer::Depthwise { input, k, stride, pad, channels: c, .. } => {
                let (ih, iw, _) = shapes[*input];
                (out_size(ih, *k, *stride, *pad).0, out_size(iw, *k, *stride, *pad).0, *c)
            }
            Layer::Add { a, .. } => shapes[*a],
            Layer::Upsample2 { input } => {
                let (ih, iw, c) = shapes[*input];
                (2 * ih, 2 * iw, c)
            }
        };
        shapes.push(s);
    }
    shapes
}

/// Output size and the padding before the first tap, per axis.
pub fn out_size(input: usize, k: usize, stride: usize, pad: Pad) -> (usize, usize) {
    match pad {
        Pad::Same => {
            let out = input.div_ceil(stride);
            let total = ((out - 1) * stride + k).saturating_sub(input);
            (out, total / 2)
        }
        Pad::Valid => ((input.saturating_sub(k)) / stride + 1, 0),
    }
}

impl ConvNet {
    /// Checks that every layer's weights exist with the shape its config gives, and that
    /// every layer reads a value computed before it with the channels it expects.
    pub fn new(cfg: ConvNetConfig, weights: HashMap<String, Vec<f32>>, what: &str) -> Result<ConvNet> {
        let mut channels = vec![3usize];
        let need = |name: &str, len: usize| -> Result<()> {
            match weights.get(name) {
                None => bail!("{what}: tensor {name:?} is missing"),
                Some(w) if w.len() != len => bail!("{what}: tensor {name:?}: shape of {} values, expected {len}", w.len()),
                _ => Ok(()),
            }
        };
        for (i, l) in cfg.layers.iter().enumerate() {
            let read = |v: usize| -> Result<usize> { channels.get(v).copied().with_context(|| format!("{what}: layer {i} reads value {v}, which is not computed before it")) };
            let c = match l {
                Layer::Conv { input, k, cin, cout, name, stride, .. } => {
                    if read(*input)? != *cin || *k == 0 || *stride == 0 {
                        bail!("{what}: layer {i} ({name}): reads {} channels, expected cin {cin}, k and stride at least 1", read(*input)?);
                    }
                    need(&format!("{name}.w"), cout * k * k * cin)?;
                    need(&format!("{name}.b"), *cout)?;
                    *cout
                }
                Layer::Depthwise { input, k, channels: c, bias, name, stride, .. } => {
                    if read(*input)? != *c || *k == 0 || *stride == 0 {
                        bail!("{what}: layer {i} ({name}): reads {} channels, expected {c}, k and stride at least 1", read(*input)?);
                    }
                    need(&format!("{name}.w"), k * k * c)?;
                    if *bias {
                        need(&format!("{name}.b"), *c)?;
                    }
                    *c
                }
                Layer::Add { a, b } => {
                    if read(*a)? != read(*b)? {
                        bail!("{what}: layer {i} adds values of {} and {} channels", read(*a)?, read(*b)?);
                    }
                    read(*a)?
                }
                Layer::Upsample2 { input } => read(*input)?,
            };
            channels.push(c);
        }
        if cfg.layers.is_empty() {
            bail!("{what}: no layers");
        }
        Ok(ConvNet { cfg, weights })
    }

    /// From a safetensors file's tensors (F16 or F32).
    pub fn from_tensors(cfg: ConvNetConfig, tensors: HashMap<String, candle_core::Tensor>, what: &str) -> Result<ConvNet> {
        let mut weights = HashMap::new();
        for (k, t) in tensors {
            let v: Vec<f32> = t.to_dtype(candle_core::DType::F32)?.flatten_all()?.to_vec1()?;
            weights.insert(k, v);
        }
        ConvNet::new(cfg, weights, what)
    }

    /// The network's input from the detector's (B, C, S, S) crops, whose first three
    /// channels are RGB - 0.5 (the rest, such as the prior, are not read).
    pub fn from_unit_nchw(&self, x: &[f32], b: usize, s: usize, channels: usize) -> Nhwc {
        let sp = &self.cfg.input;
        let mut out = Nhwc::zeros(b, s, s, 3);
        for n in 0..b {
            for c in 0..3 {
                let plane = &x[(n * channels + c) * s * s..][..s * s];
                for (p, v) in plane.iter().enumerate() {
                    out.data[(n * s * s + p) * 3 + c] = (v + 0.5) * 255.0 * sp.scale[c] + sp.offset[c];
                }
            }
        }
        out
    }

    /// Reads `DIR/NAME.json` and `DIR/NAME.safetensors`.
    pub fn load(dir: &Path, name: &str) -> Result<ConvNet> {
        let (json, st) = crate::weights::paths(dir, name);
        let cfg: ConvNetConfig = crate::weights::read_config(&json)?;
        if cfg.kind != "convnet" {
            bail!("{}: kind {:?}, expected \"convnet\"", json.display(), cfg.kind);
        }
        Self::from_tensors(cfg, crate::weights::read_safetensors(&st)?, &st.display().to_string())
    }

    /// This network with a 1x1 convolution of `cout` channels appended to its output (a
    /// new head on pretrained features), its weights drawn from N(0, (0.1 / sqrt cin)^2)
    /// so the head starts near zero, biases 0; `size` is the square input it will see.
    pub fn with_head(&self, cout: usize, size: usize, seed: u64) -> Result<ConvNet> {
        use rand::SeedableRng;
        use rand_distr::Distribution;
        let cin = self.out_channels();
        let mut cfg = self.cfg.clone();
        cfg.input.height = size;
        cfg.input.width = size;
        cfg.layers.push(Layer::Conv { input: cfg.layers.len(), k: 1, stride: 1, pad: Pad::Valid, act: Act::None, cin, cout, name: "head".into() });
        cfg.node_names.push("head".into());
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let normal = rand_distr::Normal::new(0.0f32, 0.1 / (cin as f32).sqrt()).map_err(|e| anyhow::anyhow!("head init: {e}"))?;
        let mut weights = self.weights.clone();
        weights.insert("head.w".into(), (0..cout * cin).map(|_| normal.sample(&mut rng)).collect());
        weights.insert("head.b".into(), vec![0.0; cout]);
        ConvNet::new(cfg, weights, "the network with its new head")
    }

    /// This detector network (its last layer a 1x1 head giving `maps` maps at stride s)
    /// with a branch that gives the same maps at stride s / 2 (see [`fine_head_layers`]).
    /// The branch's last convolution starts at zero, so the new network's maps start as
    /// the old ones bilinearly up-sampled: training begins from what the old one knew.
    /// A network that already has the branch is returned unchanged (a resumed run).
    pub fn with_fine_head(&self, width: usize, seed: u64) -> Result<ConvNet> {
        use rand::{Rng, SeedableRng};
        if self.weights.contains_key("fine_out.w") {
            return Ok(self.clone());
        }
        let (layers, fresh) = fine_head_layers(&self.cfg, width)?;
        let mut cfg = self.cfg.clone();
        for l in &layers {
            cfg.node_names.push(match l {
                Layer::Conv { name, .. } | Layer::Depthwise { name, .. } => name.clone(),
                _ => String::new(),
            });
        }
        cfg.layers.extend(layers);
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut weights = self.weights.clone();
        for t in fresh {
            let bound = 1.0 / (t.fan_in as f32).sqrt();
            weights.insert(format!("{}.w", t.name), (0..t.len).map(|_| if t.zero { 0.0 } else { rng.random_range(-bound..bound) }).collect());
            weights.insert(format!("{}.b", t.name), vec![0.0; t.outputs]);
        }
        ConvNet::new(cfg, weights, "the network with its fine head")
    }

    /// The same graph with every weight and bias drawn anew as PyTorch initialises a
    /// convolution: uniform in +-1 / sqrt(fan_in), fan_in = k k cin (k k for a depthwise
    /// filter). The "from random weights" arm of the pretrained comparison.
    pub fn reinitialised(&self, seed: u64) -> Result<ConvNet> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let mut weights = HashMap::new();
        for l in &self.cfg.layers {
            let (name, fan_in) = match l {
                Layer::Conv { name, k, cin, .. } => (name, k * k * cin),
                Layer::Depthwise { name, k, .. } => (name, k * k),
                _ => continue,
            };
            let bound = 1.0 / (fan_in as f32).sqrt();
            for suffix in [".w", ".b"] {
                let key = format!("{name}{suffix}");
                if let Some(old) = self.weights.get(&key) {
                    weights.insert(key, (0..old.len()).map(|_| rng.random_range(-bound..bound)).collect());
                }
            }
        }
        ConvNet::new(self.cfg.clone(), weights, "the re-initialised network")
    }

    /// Multiply-adds x 2 of one forward pass for one input image (convolutions only).
    pub fn flops(&self) -> u64 {
        let shapes = self.cfg.shapes(self.cfg.input.height, self.cfg.input.width);
        let mut total = 0u64;
        for (l, &(oh, ow, _)) in self.cfg.layers.iter().zip(&shapes[1..]) {
            let per_px = match l {
                Layer::Conv { k, cin, cout, .. } => k * k * cin * cout,
                Layer::Depthwise { k, channels, .. } => k * k * channels,
                _ => 0,
            };
            total += 2 * (oh * ow * per_px) as u64;
        }
        total
    }

    /// Channels of the last layer's output.
    pub fn out_channels(&self) -> usize {
        self.cfg.shapes(self.cfg.input.height, self.cfg.input.width).last().map_or(3, |s| s.2)
    }

    /// Raw RGB pixels (n images of the input size, HWC, 0..255) normalised as the
    /// network expects.
    pub fn normalise(&self, rgb: &[u8], n: usize) -> Result<Nhwc> {
        let s = &self.cfg.input;
        if rgb.len() != n * s.height * s.width * 3 {
            bail!("convnet input: {} bytes, expected {n} images of {}x{}x3", rgb.len(), s.height, s.width);
        }
        let data = rgb.iter().enumerate().map(|(i, &p)| p as f32 * s.scale[i % 3] + s.offset[i % 3]).collect();
        Ok(Nhwc { n, h: s.height, w: s.width, c: 3, data })
    }

    /// Every value of the graph for input `x` (value 0 is `x`).
    pub fn forward_all(&self, x: Nhwc) -> Vec<Nhwc> {
        let mut vals = vec![x];
        for l in &self.cfg.layers {
            let y = match l {
                Layer::Conv { input, k, stride, pad, act, cout, name, .. } => conv(&vals[*input], &self.weights[&format!("{name}.w")], &self.weights[&format!("{name}.b")], *k, *stride, *pad, *act, *cout),
                Layer::Depthwise { input, k, stride, pad, act, bias, name, .. } => {
                    let b = if *bias { Some(self.weights[&format!("{name}.b")].as_slice()) } else { None };
                    depthwise(&vals[*input], &self.weights[&format!("{name}.w")], b, *k, *stride, *pad, *act)
                }
                Layer::Add { a, b } => {
                    let mut y = vals[*a].clone();
                    add_assign(&mut y.data, &vals[*b].data);
                    y
                }
                Layer::Upsample2 { input } => upsample2(&vals[*input]),
            };
            vals.push(y);
        }
        vals
    }

    /// The last layer's output for `x`.
    pub fn forward(&self, x: Nhwc) -> Nhwc {
        self.forward_all(x).pop().unwrap_or_else(|| Nhwc::zeros(0, 0, 0, 0))
    }
}

/// Convolution with weights (O, KH, KW, I): im2col rows of (KH, KW, I) times the weights'
/// transpose (a 1x1 stride-1 convolution is the product itself).
#[allow(clippy::too_many_arguments)]
pub fn conv(x: &Nhwc, w: &[f32], b: &[f32], k: usize, stride: usize, pad: Pad, act: Act, cout: usize) -> Nhwc {
    use crate::infer::matmul::{matmul, Mat};
    let (oh, _) = out_size(x.h, k, stride, pad);
    let (ow, _) = out_size(x.w, k, stride, pad);
    let kk = k * k * x.c;
    let owned;
    let cols: &[f32] = if k == 1 && stride == 1 {
        &x.data
    } else {
        owned = im2col(x, k, stride, pad);
        &owned
    };
    let mut y = Nhwc::zeros(x.n, oh, ow, cout);
    let p = y.pixels();
    matmul(&mut y.data, cout, p, cout, kk, Mat::n(cols, kk), Mat::t(w, kk), false);
    y.data.par_chunks_mut(cout * (CHUNK / cout).max(1)).for_each(|rows| {
        for px in rows.chunks_exact_mut(cout) {
            px.iter_mut().zip(b).for_each(|(v, b)| *v = act.apply(*v + b));
        }
    });
    y
}

/// The (KH, KW, I) taps of every output pixel of a convolution of `x`, row-major, zeros
/// where a tap falls outside the image.
pub fn im2col(x: &Nhwc, k: usize, stride: usize, pad: Pad) -> Vec<f32> {
    let (kk, c) = (k * k * x.c, x.c);
    let opix = out_size(x.h, k, stride, pad).0 * out_size(x.w, k, stride, pad).0;
    let mut cols = vec![0f32; x.n * opix * kk];
    cols.par_chunks_mut(opix * kk).zip(x.data.par_chunks(x.image_len())).for_each(|(cols, xi)| {
        for_each_tap_of_image(x, k, stride, pad, |row, tap, src| cols[row * kk + tap * c..][..c].copy_from_slice(&xi[src..src + c]))
    });
    cols
}

/// Output pixels of one image of a k x k convolution of `x`.
pub fn out_pixels(x: &Nhwc, k: usize, stride: usize, pad: Pad) -> usize {
    out_size(x.h, k, stride, pad).0 * out_size(x.w, k, stride, pad).0
}

/// Calls `f(output pixel, tap index ky * k + kx, offset of the tap's pixel)` for every tap
/// of a k x k convolution that falls inside one image of `x`'s size, the output pixel and
/// the offset counted from that image's start (callers run one image per task).
pub fn for_each_tap_of_image(x: &Nhwc, k: usize, stride: usize, pad: Pad, mut f: impl FnMut(usize, usize, usize)) {
    let (oh, pt) = out_size(x.h, k, stride, pad);
    let (ow, pl) = out_size(x.w, k, stride, pad);
    for oy in 0..oh {
        for ky in 0..k {
            let iy = (oy * stride + ky) as isize - pt as isize;
            if iy < 0 || iy >= x.h as isize {
                continue;
            }
            for ox in 0..ow {
                for kx in 0..k {
                    let ix = (ox * stride + kx) as isize - pl as isize;
                    if ix < 0 || ix >= x.w as isize {
                        continue;
                    }
                    f(oy * ow + ox, ky * k + kx, (iy as usize * x.w + ix as usize) * x.c);
                }
            }
        }
    }
}

/// Depthwise convolution (one k x k filter per channel, weights (KH, KW, C)).
pub fn depthwise(x: &Nhwc, w: &[f32], b: Option<&[f32]>, k: usize, stride: usize, pad: Pad, act: Act) -> Nhwc {
    let c = x.c;
    let mut y = Nhwc::zeros(x.n, out_size(x.h, k, stride, pad).0, out_size(x.w, k, stride, pad).0, c);
    if c % LANES == 0 {
        // one output row per task, so that a single image (online detection) uses every
        // core; each output is the same sum whatever the split
        let (oh, row_len) = (y.h, y.w * c);
        let ilen = x.image_len();
        y.data.par_chunks_mut(row_len).enumerate().for_each(|(r, yr)| {
            let (img, oy) = (r / oh, r % oh);
            depthwise_row_lanes(x, &x.data[img * ilen..][..ilen], yr, oy, w, b, k, stride, pad, act)
        });
        return y;
    }
    let olen = y.image_len();
    y.data.par_chunks_mut(olen).zip(x.data.par_chunks(x.image_len())).for_each(|(yi, xi)| {
        for_each_tap_of_image(x, k, stride, pad, |row, tap, src| {
            let (out, xs, wt) = (&mut yi[row * c..][..c], &xi[src..src + c], &w[tap * c..][..c]);
            for ch in 0..c {
                out[ch] += xs[ch] * wt[ch];
            }
        });
        for px in yi.chunks_exact_mut(c) {
            for (ch, v) in px.iter_mut().enumerate() {
                *v = act.apply(*v + b.map_or(0.0, |b| b[ch]));
            }
        }
    });
    y
}

/// Channels a depthwise accumulator block holds (one AVX register).
const LANES: usize = 8;

/// Output row `oy` of [`depthwise`] of one image whose channel count is a multiple of
/// [`LANES`]: per output pixel, each block of channels sums its taps in registers and is
/// stored once (the general loop adds each tap into memory). The taps are added in the
/// same order from 0, then the bias, so the results are the general loop's to the bit.
#[allow(clippy::too_many_arguments)]
fn depthwise_row_lanes(x: &Nhwc, xi: &[f32], yr: &mut [f32], oy: usize, w: &[f32], b: Option<&[f32]>, k: usize, stride: usize, pad: Pad, act: Act) {
    let c = x.c;
    let (_, pt) = out_size(x.h, k, stride, pad);
    let (ow, pl) = out_size(x.w, k, stride, pad);
    let mut taps: Vec<(usize, usize)> = Vec::with_capacity(k * k);
    for ox in 0..ow {
        taps.clear();
        for ky in 0..k {
            let iy = (oy * stride + ky) as isize - pt as isize;
            if iy < 0 || iy >= x.h as isize {
                continue;
            }
            for kx in 0..k {
                let ix = (ox * stride + kx) as isize - pl as isize;
                if ix >= 0 && ix < x.w as isize {
                    taps.push(((iy as usize * x.w + ix as usize) * c, (ky * k + kx) * c));
                }
            }
        }
        let out = &mut yr[ox * c..][..c];
        for (cb, out) in out.chunks_exact_mut(LANES).enumerate() {
            let o = cb * LANES;
            let mut acc = [0f32; LANES];
            for &(src, wt) in &taps {
                let (xs, ws) = (&xi[src + o..][..LANES], &w[wt + o..][..LANES]);
                for j in 0..LANES {
                    acc[j] += xs[j] * ws[j];
                }
            }
            for j in 0..LANES {
                out[j] = act.apply(acc[j] + b.map_or(0.0, |b| b[o + j]));
            }
        }
    }
}

/// The two source indices and the weight of the second for output index `o` of a 2x
/// half-pixel up-sampling of `len` samples.
pub fn upsample_taps(o: usize, len: usize) -> (usize, usize, f32) {
    let src = (o as f32 + 0.5) * 0.5 - 0.5;
    let f = src.floor();
    let lo = f.max(0.0) as usize;
    let hi = (src.ceil().max(0.0) as usize).min(len - 1);
    (lo.min(len - 1), hi, src - f.max(0.0))
}

/// Bilinear 2x up-sampling with half-pixel centres.
pub fn upsample2(x: &Nhwc) -> Nhwc {
    let (oh, ow, c) = (2 * x.h, 2 * x.w, x.c);
    let mut y = Nhwc::zeros(x.n, oh, ow, c);
    let olen = y.image_len();
    y.data.par_chunks_mut(olen).zip(x.data.par_chunks(x.image_len())).for_each(|(yi, xi)| {
        for oy in 0..oh {
            let (y0, y1, fy) = upsample_taps(oy, x.h);
            for ox in 0..ow {
                let (x0, x1, fx) = upsample_taps(ox, x.w);
                let at = |yy: usize, xx: usize| &xi[(yy * x.w + xx) * c..][..c];
                let (a, b, cc, d) = (at(y0, x0), at(y0, x1), at(y1, x0), at(y1, x1));
                let out = &mut yi[(oy * ow + ox) * c..][..c];
                for ch in 0..c {
                    let top = a[ch] + (b[ch] - a[ch]) * fx;
                    let bottom = cc[ch] + (d[ch] - cc[ch]) * fx;
                    out[ch] = top + (bottom - top) * fy;
                }
            }
        }
    });
    y
}

/// The fixed test image of `scripts/movenet-reference.mjs` (integer arithmetic, so both
/// sides draw the same pixels), `size` x `size` RGB.
pub fn reference_image(size: usize) -> Vec<u8> {
    let mut px = vec![0u8; size * size * 3];
    for y in 0..size {
        for x in 0..size {
            for c in 0..3 {
                let v = (x * x * 7 + y * y * 3 + x * y * (c + 1) + 40 * c) % 256;
                let inside = x > 60 && x < 120 && y > 40 && y < 150;
                px[(y * size + x) * 3 + c] = if inside { 255 - v } else { v } as u8;
            }
        }
    }
    px
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_padding_puts_the_odd_pixel_last() {
        assert_eq!(out_size(192, 3, 2, Pad::Same), (96, 0));
        assert_eq!(out_size(193, 3, 2, Pad::Same), (97, 1));
        assert_eq!(out_size(48, 3, 1, Pad::Same), (48, 1));
        assert_eq!(out_size(48, 1, 1, Pad::Valid), (48, 0));
    }

    /// The fine head starts as the old maps up-sampled, exactly, at twice their size; it
    /// reads the finest value with the fewest channels; adding it twice changes nothing.
    #[test]
    fn a_fine_head_starts_as_the_old_maps_upsampled() {
        let old = crate::gpu::selftest::convnet::example_net(5).unwrap().with_head(3, 8, 1).unwrap();
        let fine = old.with_fine_head(4, 2).unwrap();
        let x = Nhwc { n: 2, h: 8, w: 8, c: 3, data: (0..2 * 8 * 8 * 3).map(|i| ((i * 29) % 53) as f32 / 26.0 - 1.0).collect() };
        let (a, b) = (old.forward(x.clone()), fine.forward(x));
        assert_eq!((a.h, b.h, b.c), (4, 8, 3));
        assert_eq!(upsample2(&a).data, b.data);
        assert!(matches!(fine.cfg.layers.iter().rev().nth(6), Some(Layer::Conv { input: 0, name, .. }) if name == "fine_lateral"));
        assert_eq!(fine.with_fine_head(4, 3).unwrap().cfg.layers.len(), fine.cfg.layers.len());
        assert!(fine_head_layers(&ConvNetConfig::example(), 4).is_err(), "the example ends in a 3x3 convolution, not a head");
    }

    #[test]
    fn upsampling_interpolates_between_centres() {
        // 1 x 2 x 1 image [0, 4] -> [0, 1, 3, 4] along x, rows repeated
        let x = Nhwc { n: 1, h: 1, w: 2, c: 1, data: vec![0.0, 4.0] };
        let y = upsample2(&x);
        assert_eq!((y.h, y.w), (2, 4));
        assert_eq!(&y.data[..4], &[0.0, 1.0, 3.0, 4.0]);
        assert_eq!(&y.data[4..], &[0.0, 1.0, 3.0, 4.0]);
    }

    /// The register-blocked depthwise path (channels a multiple of 8) gives the general
    /// loop's values to the bit, both paddings and strides, with and without bias.
    #[test]
    fn depthwise_lanes_equal_the_general_loop() {
        let x = Nhwc { n: 2, h: 7, w: 6, c: 16, data: (0..2 * 7 * 6 * 16).map(|i| ((i * 37) % 101) as f32 / 50.0 - 1.0).collect() };
        let w: Vec<f32> = (0..9 * 16).map(|i| ((i * 13) % 17) as f32 / 8.0 - 1.0).collect();
        let b: Vec<f32> = (0..16).map(|i| i as f32 / 16.0 - 0.5).collect();
        for (stride, pad, bias) in [(1, Pad::Same, true), (2, Pad::Same, false), (1, Pad::Valid, false), (2, Pad::Valid, true)] {
            let fast = depthwise(&x, &w, bias.then_some(&b[..]), 3, stride, pad, Act::Relu6);
            // the general loop: the same input with one channel more (not a multiple of 8), sliced
            let wide = Nhwc { c: 17, data: x.data.chunks(16).flat_map(|p| p.iter().copied().chain([0.0])).collect(), ..x.clone() };
            let ww: Vec<f32> = w.chunks(16).flat_map(|t| t.iter().copied().chain([0.0])).collect();
            let bw: Vec<f32> = b.iter().copied().chain([0.0]).collect();
            let slow = depthwise(&wide, &ww, bias.then_some(&bw[..]), 3, stride, pad, Act::Relu6);
            let slow: Vec<f32> = slow.data.chunks(17).flat_map(|p| p[..16].to_vec()).collect();
            assert_eq!(fast.data, slow, "stride {stride} {pad:?} bias {bias}");
        }
    }

    #[test]
    fn conv_by_im2col_matches_direct_sums() {
        // 1 x 3 x 3 x 2 input, 2 output channels, k 3, stride 2, SAME
        let x = Nhwc { n: 1, h: 3, w: 3, c: 2, data: (0..18).map(|i| i as f32 * 0.1 - 0.5).collect() };
        let w: Vec<f32> = (0..2 * 9 * 2).map(|i| ((i * 7) % 5) as f32 * 0.2 - 0.4).collect();
        let b = [0.1, -0.2];
        let y = conv(&x, &w, &b, 3, 2, Pad::Same, Act::None, 2);
        assert_eq!((y.h, y.w), (2, 2));
        let (_, pt) = out_size(3, 3, 2, Pad::Same);
        for oy in 0..2 {
            for ox in 0..2 {
                for o in 0..2 {
                    let mut s = b[o];
                    for ky in 0..3 {
                        for kx in 0..3 {
                            let (iy, ix) = ((oy * 2 + ky) as isize - pt as isize, (ox * 2 + kx) as isize - pt as isize);
                            if iy < 0 || ix < 0 || iy >= 3 || ix >= 3 {
                                continue;
                            }
                            for i in 0..2 {
                                s += x.data[((iy * 3 + ix) * 2) as usize + i] * w[((o * 3 + ky) * 3 + kx) * 2 + i];
                            }
                        }
                    }
                    assert!((y.data[(oy * 2 + ox) * 2 + o] - s).abs() < 1e-5);
                }
            }
        }
    }
}

/// A weight tensor that [`fine_head_layers`] adds: `len` values drawn from +-1 / sqrt(fan_in)
/// (or zeros), and a zero bias of `outputs` values.
pub struct FreshTensor {
    pub name: String,
    pub len: usize,
    pub fan_in: usize,
    pub outputs: usize,
    pub zero: bool,
}

/// The layers that [`ConvNet::with_fine_head`] appends, and their new weights. With H the head (the last layer, a 1x1 convolution
/// of the features F at stride s) and L the value at stride s / 2 with the fewest
/// channels (latest on ties; MoveNet's first block output, 16 channels):
///
///   out = up2(H) + conv1x1_out(relu(conv1x1(relu(dw3x3(up2(conv1x1(F)) + conv1x1(L))))))
///
/// `width` channels in the branch. up2(H) carries the old maps; the branch adds what the
/// finer features L see, at a cost of about `width` x 70 multiply-adds per output pixel.
pub fn fine_head_layers(cfg: &ConvNetConfig, width: usize) -> Result<(Vec<Layer>, Vec<FreshTensor>)> {
    let (input, maps, head_in) = match cfg.layers.last() {
        Some(Layer::Conv { input, k: 1, stride: 1, cin, cout, .. }) => (*input, *cout, *cin),
        _ => bail!("fine head: the network's last layer is not a 1x1 convolution (a head)"),
    };
    let size = cfg.input.height;
    let shapes = cfg.shapes(size, cfg.input.width);
    let (hh, _, _) = *shapes.last().expect("value 0, the input, is always there");
    let lateral = (0..shapes.len())
        .filter(|&v| shapes[v].0 == 2 * hh)
        .min_by_key(|&v| (shapes[v].2, usize::MAX - v))
        .with_context(|| format!("fine head: no value at twice the head's {hh} x {hh} resolution"))?;
    let lat_c = shapes[lateral].2;
    let n = cfg.layers.len(); // the head writes value n
    let conv = |input, k, act, cin, cout, name: &str| Layer::Conv { input, k, stride: 1, pad: if k == 1 { Pad::Valid } else { Pad::Same }, act, cin, cout, name: name.into() };
    let layers = vec![
        conv(input, 1, Act::None, head_in, width, "fine_reduce"),                                    // n + 1: (s, width)
        Layer::Upsample2 { input: n + 1 },                                                            // n + 2: (s / 2, width)
        conv(lateral, 1, Act::None, lat_c, width, "fine_lateral"),                                    // n + 3
        Layer::Add { a: n + 2, b: n + 3 },                                                            // n + 4
        Layer::Depthwise { input: n + 4, k: 3, stride: 1, pad: Pad::Same, act: Act::Relu, channels: width, bias: true, name: "fine_dw".into() }, // n + 5
        conv(n + 5, 1, Act::Relu, width, width, "fine_pw"),                                           // n + 6
        conv(n + 6, 1, Act::None, width, maps, "fine_out"),                                           // n + 7: zero at start
        Layer::Upsample2 { input: n },                                                                // n + 8: the old maps
        Layer::Add { a: n + 8, b: n + 7 },                                                            // n + 9: the maps at s / 2
    ];
    let t = |name: &str, outputs: usize, fan_in: usize, per_output: usize, zero: bool| FreshTensor { name: name.into(), len: outputs * per_output, fan_in, outputs, zero };
    let fresh = vec![
        t("fine_reduce", width, head_in, head_in, false),
        t("fine_lateral", width, lat_c, lat_c, false),
        t("fine_dw", width, 9, 9, false), // depthwise: (3, 3, C)
        t("fine_pw", width, width, width, false),
        t("fine_out", maps, width, width, true),
    ];
    Ok((layers, fresh))
}
