//! Splitting a batch run over N processes (`--shard I/N`): shard I takes a contiguous
//! block of whole sequences, so online tracking, which runs along a sequence, is never cut,
//! and every frame keeps the number it has in the whole run (its sampler noise), so a
//! shard writes exactly the lines the unsharded run writes for those sequences.
//!
//! Blocks rather than every N-th sequence: the shards' outputs, taken in shard order, are
//! then the unsharded output in its own order, so a one-file merge is a concatenation.
//! Shards count from 0, as `SLURM_ARRAY_TASK_ID` (with `--array=0-(N-1)`) and a
//! Kubernetes Indexed Job's `JOB_COMPLETION_INDEX` do.

use std::ops::Range;
use std::str::FromStr;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// Which share, from 0.
    pub index: usize,
    /// How many shares.
    pub count: usize,
}

impl Default for Shard {
    fn default() -> Self {
        Shard::ALL
    }
}

impl Shard {
    /// The whole run (0/1).
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    pub fn new(index: usize, count: usize) -> Result<Shard, String> {
        if count == 0 {
            return Err(format!("{index}/{count}: N (the number of shards) must be at least 1"));
        }
        if index >= count {
            return Err(format!("{index}/{count}: shard index {index} is out of range; expected 0 <= I < N (shards count from 0, as SLURM_ARRAY_TASK_ID and JOB_COMPLETION_INDEX do)"));
        }
        Ok(Shard { index, count })
    }

    pub fn is_all(&self) -> bool {
        self.count == 1
    }

    /// The items (sequences) of `n` this shard takes: block I of N near-equal contiguous
    /// blocks (sizes differ by at most one; a shard may get none when N > n).
    pub fn range(&self, n: usize) -> Range<usize> {
        // u128: no overflow for any n and count a machine can hold
        let at = |i: usize| (n as u128 * i as u128 / self.count as u128) as usize;
        at(self.index)..at(self.index + 1)
    }
}

impl FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Shard, String> {
        let form = || format!("{s:?}: expected I/N with whole numbers 0 <= I < N, e.g. 0/4 (shard 0 of 4)");
        let (i, n) = s.split_once('/').ok_or_else(form)?;
        let num = |t: &str| t.trim().parse::<usize>().map_err(|_| form());
        Shard::new(num(i)?, num(n)?)
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_cover_every_item_once_in_order() {
        for n in 0..40 {
            for count in 1..9 {
                let ranges: Vec<Range<usize>> = (0..count).map(|i| Shard::new(i, count).unwrap().range(n)).collect();
                let all: Vec<usize> = ranges.iter().flat_map(|r| r.clone()).collect();
                assert_eq!(all, (0..n).collect::<Vec<_>>(), "n {n}, {count} shards");
                let (lo, hi) = ranges.iter().fold((usize::MAX, 0), |(lo, hi), r| (lo.min(r.len()), hi.max(r.len())));
                assert!(hi - lo <= 1, "n {n}, {count} shards: sizes {lo}..{hi}");
            }
        }
        assert_eq!(Shard::ALL.range(7), 0..7);
    }

    #[test]
    fn bad_values_say_what_was_expected() {
        assert_eq!("2/3".parse::<Shard>().unwrap(), Shard { index: 2, count: 3 });
        assert_eq!(" 0 / 1 ".trim().parse::<Shard>().unwrap(), Shard::ALL);
        for (bad, says) in [("0/0", "at least 1"), ("3/3", "out of range"), ("a/b", "expected I/N"), ("1", "expected I/N"), ("-1/3", "expected I/N"), ("1/2/3", "expected I/N"), ("", "expected I/N")] {
            let e = bad.parse::<Shard>().unwrap_err();
            assert!(e.contains(says), "{bad:?}: {e}");
        }
    }
}
