//! Counter-based Gaussian noise: Philox 4x32-10 and Box-Muller. Noise element i of stream
//! (seed, step) is a pure function of its coordinates, so a WGSL kernel computing the same
//! function gives the same samples on every device, in any order.

const M0: u32 = 0xD251_1F53;
const M1: u32 = 0xCD9E_8D57;
const W0: u32 = 0x9E37_79B9;
const W1: u32 = 0xBB67_AE85;

/// Philox 4x32 with 10 rounds.
pub fn philox4x32(mut ctr: [u32; 4], mut key: [u32; 2]) -> [u32; 4] {
    for _ in 0..10 {
        let p0 = (M0 as u64) * (ctr[0] as u64);
        let p1 = (M1 as u64) * (ctr[2] as u64);
        let (hi0, lo0) = ((p0 >> 32) as u32, p0 as u32);
        let (hi1, lo1) = ((p1 >> 32) as u32, p1 as u32);
        ctr = [hi1 ^ ctr[1] ^ key[0], lo1, hi0 ^ ctr[3] ^ key[1], lo0];
        key = [key[0].wrapping_add(W0), key[1].wrapping_add(W1)];
    }
    ctr
}

/// One stream of standard normal noise, addressed by element index.
#[derive(Debug, Clone, Copy)]
pub struct NoiseStream {
    pub seed: u64,
    /// Which draw (e.g. sampler step, frame) this stream is for.
    pub stream: u64,
}

impl NoiseStream {
    pub fn new(seed: u64, stream: u64) -> Self {
        NoiseStream { seed, stream }
    }

    /// Four normals for block `block` (elements 4 block .. 4 block + 3).
    pub fn block(&self, block: u32) -> [f32; 4] {
        let key = [self.seed as u32, (self.seed >> 32) as u32];
        let r = philox4x32([block, 0, self.stream as u32, (self.stream >> 32) as u32], key);
        // uniforms in (0, 1]: never log(0)
        let u = r.map(|v| ((v >> 8) as f32 + 1.0) * (1.0 / 16_777_216.0));
        let (r0, r1) = ((-2.0 * u[0].ln()).sqrt(), (-2.0 * u[2].ln()).sqrt());
        let (t0, t1) = (std::f32::consts::TAU * u[1], std::f32::consts::TAU * u[3]);
        [r0 * t0.cos(), r0 * t0.sin(), r1 * t1.cos(), r1 * t1.sin()]
    }

    /// `n` normals, elements 0..n.
    pub fn fill(&self, n: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(n + 3);
        for b in 0..n.div_ceil(4) {
            out.extend_from_slice(&self.block(b as u32));
        }
        out.truncate(n);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn philox_known_answer() {
        // Random123 known-answer test for philox4x32-10 with zero counter and key.
        assert_eq!(philox4x32([0; 4], [0; 2]), [0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8]);
    }

    #[test]
    fn normals_have_unit_moments() {
        let v = NoiseStream::new(7, 3).fill(200_000);
        let mean = v.iter().sum::<f32>() / v.len() as f32;
        let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / v.len() as f32;
        assert!(mean.abs() < 0.01 && (var - 1.0).abs() < 0.01, "{mean} {var}");
    }
}
