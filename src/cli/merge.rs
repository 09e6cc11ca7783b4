//! `merge`: the per-sequence files of a run (`--per-sequence`, every shard of it) joined
//! into the one file the unsharded run writes.

use anyhow::Result;
use robokeygen::data::batch_output::merge_sequence_outputs;
use robokeygen::data::dream::scan_dataset;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct MergeArgs {
    /// The input the run read (a folder of sequence folders).
    pub dataset: PathBuf,
    /// The run's --out folder (one FILE.jsonl per sequence).
    pub lines: PathBuf,
    /// The joined file, written atomically.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn merge(a: MergeArgs) -> Result<()> {
    let ds = scan_dataset(&a.dataset)?;
    let r = merge_sequence_outputs(&ds, &a.lines, &a.out)?;
    outln!("merge: {} sequences, {} lines -> {}", r.sequences, r.lines, a.out.display());
    Ok(())
}
