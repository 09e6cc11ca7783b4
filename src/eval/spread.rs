//! How far an AUC could move on another draw of the same kind of test set: a bootstrap over
//! whole sequences. Online, a sequence's frames stand or fall together (a first frame
//! lifted into a wrong pose stays there), so the frames of one sequence are not independent
//! draws and a per-frame interval would be far too narrow. On the 30-sequence rendered test
//! sets the online AUC's 90 % interval was 8-10 points either way, wider than most of the
//! differences between detectors that were compared on them; on 100 sequences, about 5.

use super::{auc, AUC_MAX};
use rand::{Rng, SeedableRng};

/// The spread of AUC@0.1 m over resampled sets of sequences.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AucSpread {
    /// Sequences resampled (a frame name's folder; a name without one is its own).
    pub sequences: usize,
    /// Standard deviation of the resampled AUCs.
    pub sd: f64,
    /// The 5th and 95th percentiles: a 90 % interval.
    pub lo: f64,
    pub hi: f64,
}

/// Resamples drawn by [`auc_spread`]; its seed is fixed, so a report is reproducible.
pub const RESAMPLES: usize = 1000;
const SEED: u64 = 0x5eed_5eed;

/// The sequence of a frame name: all before its last `/` (the frame itself without one).
fn sequence_of(frame: &str) -> &str {
    frame.rsplit_once('/').map_or(frame, |(seq, _)| seq)
}

/// Bootstrap of the AUC over sequences: `per_frame` is (frame name, ADD in metres, +inf for
/// a miss), as [`super::evaluate`] returns it. None with fewer than 2 sequences.
pub fn auc_spread(per_frame: &[(String, f64)]) -> Option<AucSpread> {
    let mut index: std::collections::HashMap<&str, usize> = std::collections::HashMap::new();
    let mut groups: Vec<Vec<f64>> = Vec::new();
    for (name, a) in per_frame {
        let g = *index.entry(sequence_of(name)).or_insert_with(|| {
            groups.push(Vec::new());
            groups.len() - 1
        });
        groups[g].push(*a);
    }
    if groups.len() < 2 {
        return None;
    }
    let mut rng = rand::rngs::StdRng::seed_from_u64(SEED);
    let aucs: Vec<f64> = (0..RESAMPLES)
        .map(|_| {
            let adds: Vec<f64> = (0..groups.len()).flat_map(|_| groups[rng.random_range(0..groups.len())].iter().copied()).collect();
            auc(&adds, AUC_MAX)
        })
        .collect();
    let mean = aucs.iter().sum::<f64>() / aucs.len() as f64;
    let sd = (aucs.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / (aucs.len() - 1) as f64).sqrt();
    let [lo, hi] = super::quantiles(aucs, [0.05, 0.95]);
    Some(AucSpread { sequences: groups.len(), sd, lo, hi })
}

impl std::fmt::Display for AucSpread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "AUC 90% interval [{:.1}, {:.1}], sd {:.1} (bootstrap over {} sequences)", self.lo, self.hi, self.sd, self.sequences)
    }
}
