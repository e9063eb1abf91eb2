//! Write a checkpoint's "I saw" draft (`planner::saw_draft`) from the pairs it was trained on,
//! for a checkpoint whose run began before `train` wrote one:
//!
//! ```sh
//! cargo run --release -p planner --bin build-saw-draft -- runs/smol/stage2 \
//!     runs/smol/stage2/pairs-grounded.jsonl
//! ```

use std::path::PathBuf;

use planner::saw_draft::{SawDraft, FILE};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let (Some(checkpoint), Some(pairs)) = (
        args.next().map(PathBuf::from),
        args.next().map(PathBuf::from),
    ) else {
        return Err("usage: build-saw-draft CHECKPOINT_DIR PAIRS_JSONL".into());
    };
    // A pretrained base's tokenizer is the base's own, not a file of the checkpoint.
    let model = planner::model::SceneLlmModel::load(&checkpoint)?;
    let pairs = planner::data::cache::read_pairs(&pairs)?;
    let draft = SawDraft::of_pairs(model.tokenizer(), &pairs)?;
    let out = checkpoint.join(FILE);
    draft.save(&out)?;
    println!("wrote {} ({} contexts)", out.display(), draft.len());
    Ok(())
}
