//! Initial weights drawn from the run's seed.
//!
//! candle's `VarMap` draws each new variable from its thread generator, which no seed
//! reaches, so two runs of one `train-*` command started from two different networks, and
//! the `seed` a weights file records did not reproduce it. [`seeded`] builds the same
//! networks from the same distributions (it honours candle's `Init` hints: constants,
//! uniform, normal, Kaiming with candle's fan and gain rules) but draws each tensor from a
//! generator seeded by the run's seed and the tensor's name, so a tensor's start depends on
//! neither the thread nor the order in which the layers are built.
//!
//! It lives with the trainers because they are what it is for: each `train-*` command
//! starts its network here. Its other callers are tests that want a reproducible random
//! network (the fast CPU passes of [`crate::infer`], the training passes of
//! [`crate::train::backprop`], the DDIM sampler, `tests/`); no inference path draws from it.

use candle_core::{DType, Device, Result, Shape, Tensor, Var};
use candle_nn::init::{Init, NormalOrUniform};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{VarBuilder, VarMap};
use rand::{Rng, SeedableRng};

/// A builder whose new variables land in `varmap` (as `VarBuilder::from_varmap` would put
/// them), each drawn from `seed` and its name.
pub fn seeded(varmap: &VarMap, seed: u64, dev: &Device) -> VarBuilder<'static> {
    VarBuilder::from_backend(Box::new(Seeded { map: varmap.clone(), seed }), DType::F32, dev.clone())
}

struct Seeded {
    /// shares its variables with the caller's map (a `VarMap` clone is a handle)
    map: VarMap,
    seed: u64,
}

impl SimpleBackend for Seeded {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> Result<Tensor> {
        let mut data = self.map.data().lock().map_err(|_| candle_core::Error::Msg(format!("{name}: the variable map's lock is poisoned")))?;
        if let Some(v) = data.get(name) {
            if v.shape() != &s {
                candle_core::bail!("shape mismatch on {name}: {s:?} <> {:?}", v.shape())
            }
            return Ok(v.as_tensor().clone());
        }
        let var = Var::from_tensor(&draw(&s, h, self.seed ^ name_hash(name))?.to_dtype(dtype)?.to_device(dev)?)?;
        data.insert(name.to_string(), var.clone());
        Ok(var.as_tensor().clone())
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> Result<Tensor> {
        candle_core::bail!("{name}: a seeded builder makes variables and needs their shape")
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.map.data().lock().map(|d| d.contains_key(name)).unwrap_or(false)
    }
}

/// The values of one tensor under `init`, with candle's rules for the Kaiming scale.
fn draw(shape: &Shape, init: Init, seed: u64) -> Result<Tensor> {
    let n = shape.elem_count();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut uniform = |lo: f64, up: f64| (0..n).map(|_| (lo + (up - lo) * rng.random::<f64>()) as f32).collect::<Vec<f32>>();
    let vals = match init {
        Init::Const(c) => vec![c as f32; n],
        Init::Uniform { lo, up } => uniform(lo, up),
        Init::Randn { mean, stdev } => normal(n, mean, stdev, &mut rng),
        Init::Kaiming { dist, fan, non_linearity } => {
            let std = non_linearity.gain() / (fan.for_shape(shape) as f64).sqrt();
            match dist {
                NormalOrUniform::Uniform => uniform(-3f64.sqrt() * std, 3f64.sqrt() * std),
                NormalOrUniform::Normal => normal(n, 0.0, std, &mut rng),
            }
        }
    };
    Tensor::from_vec(vals, shape.clone(), &Device::Cpu)
}

fn normal(n: usize, mean: f64, std: f64, rng: &mut rand::rngs::StdRng) -> Vec<f32> {
    (0..n).map(|_| (mean + std * rng.sample::<f64, _>(rand_distr::StandardNormal)) as f32).collect()
}

/// FNV-1a: a hash of the name that is the same on every machine and build (std's hasher
/// promises neither).
fn name_hash(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(varmap: &VarMap, name: &str) -> Vec<f32> {
        varmap.data().lock().unwrap()[name].as_tensor().flatten_all().unwrap().to_vec1().unwrap()
    }

    fn build(seed: u64) -> VarMap {
        let varmap = VarMap::new();
        let vb = seeded(&varmap, seed, &Device::Cpu);
        candle_nn::linear(300, 200, vb.pp("a")).unwrap();
        candle_nn::conv2d_no_bias(16, 32, 3, Default::default(), vb.pp("b")).unwrap();
        varmap
    }

    #[test]
    fn one_seed_gives_one_network_and_another_seed_another() {
        let (x, y, z) = (build(5), build(5), build(6));
        for name in ["a.weight", "a.bias", "b.weight"] {
            assert_eq!(values(&x, name), values(&y, name), "{name}");
            assert_ne!(values(&x, name), values(&z, name), "{name}");
        }
        // tensors of one shape under one name prefix still differ: the name seeds the draw
        assert_ne!(values(&x, "a.weight")[..200], values(&x, "b.weight")[..200]);
    }

    #[test]
    fn draws_follow_candles_distributions() {
        let m = build(9);
        let rms = |v: &[f32]| (v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
        // Kaiming normal, fan in, ReLU gain: std sqrt(2 / fan_in)
        let (wa, wb) = (values(&m, "a.weight"), values(&m, "b.weight"));
        assert!((rms(&wa) / (2.0f64 / 300.0).sqrt() - 1.0).abs() < 0.02, "linear weight rms {}", rms(&wa));
        assert!((rms(&wb) / (2.0f64 / 144.0).sqrt() - 1.0).abs() < 0.02, "conv weight rms {}", rms(&wb));
        // linear bias: uniform within 1 / sqrt(fan_in), spread over that range
        let ba = values(&m, "a.bias");
        let bound = 1.0 / 300f32.sqrt();
        assert!(ba.iter().all(|b| b.abs() <= bound));
        assert!(ba.iter().any(|b| *b > 0.8 * bound) && ba.iter().any(|b| *b < -0.8 * bound));
    }
}
