//! The score network's coordinates: camera-frame metres normalised per axis,
//! x_n = (x - mean) / std, with statistics measured from the training sampler.

use glam::DVec3;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointNorm {
    pub mean: [f64; 3],
    pub std: [f64; 3],
}

impl PointNorm {
    /// Appends the normalised coordinates of `points` (3 per point) to `out`.
    pub fn normalise(&self, points: &[DVec3], out: &mut Vec<f32>) {
        for p in points {
            for a in 0..3 {
                out.push(((p[a] - self.mean[a]) / self.std[a]) as f32);
            }
        }
    }

    /// Camera-frame points from one normalised row (3 per point).
    pub fn denormalise(&self, row: &[f32]) -> Vec<DVec3> {
        row.chunks_exact(3)
            .map(|c| DVec3::new(
                c[0] as f64 * self.std[0] + self.mean[0],
                c[1] as f64 * self.std[1] + self.mean[1],
                c[2] as f64 * self.std[2] + self.mean[2],
            ))
            .collect()
    }
}
