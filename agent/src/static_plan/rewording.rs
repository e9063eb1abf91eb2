//! Reworded goals (`plan --goals`, e.g. `data/paraphrases/valid_seen.jsonl`): an episode's
//! goal in other words, planned beside its original.

use std::path::Path;

use anyhow::{Context, Result};
use serde::Deserialize;

/// One line of a reworded-goals file (`data/paraphrases/valid_seen.jsonl`).
#[derive(Clone, Debug, Deserialize)]
pub struct Rewording {
    pub task: String,
    pub repeat_idx: usize,
    pub paraphrase: String,
}

/// Read a reworded-goals file; errors name the file and the line.
pub fn read_rewordings(path: &Path) -> Result<Vec<Rewording>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let all = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str::<Rewording>(l).with_context(|| {
                format!(
                    "{} line {}: not a {{task, repeat_idx, paraphrase}} record",
                    path.display(),
                    i + 1
                )
            })
        })
        .collect::<Result<Vec<_>>>()?;
    anyhow::ensure!(!all.is_empty(), "{}: no reworded goals", path.display());
    Ok(all)
}
