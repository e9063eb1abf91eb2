//! Which episodes of a data file a run covers: the first N, a sample stratified by task type,
//! a shard.

use std::path::Path;

use anyhow::{Context, Result};
use envs::alfred::{episodes, read_records, Episode};

/// Which episodes of a data file a run covers (`--episodes`, `--sample`, `--seed`, `--shard`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Selection {
    /// The first N episodes in the file's order (the file is sorted by task type, so a small N
    /// is one type).
    pub first: Option<usize>,
    /// N episodes stratified by task type: each type's share of the file, its episodes drawn
    /// by `seed`, kept in the file's order.
    pub sample: Option<usize>,
    pub seed: u64,
    /// Then those whose index ≡ i (mod n).
    pub shard: Option<(usize, usize)>,
}

impl Selection {
    pub fn select(&self, mut all: Vec<Episode>) -> Vec<Episode> {
        if let Some(n) = self.first {
            all.truncate(n);
        }
        if let Some(n) = self.sample {
            all = stratified(all, n, self.seed);
        }
        match self.shard {
            Some((i, n)) => all
                .into_iter()
                .enumerate()
                .filter(|(k, _)| k % n == i)
                .map(|(_, e)| e)
                .collect(),
            None => all,
        }
    }

    /// The flags that chose, for messages (" with --sample 5 --seed 0").
    pub fn flags(&self) -> String {
        let mut chosen = Vec::new();
        if let Some(n) = self.first {
            chosen.push(format!("--episodes {n}"));
        }
        if let Some(n) = self.sample {
            chosen.push(format!("--sample {n} --seed {}", self.seed));
        }
        if let Some((i, k)) = self.shard {
            chosen.push(format!("--shard {i}/{k}"));
        }
        if chosen.is_empty() {
            String::new()
        } else {
            format!(" with {}", chosen.join(" "))
        }
    }
}

/// `n` of `all` (or all, if fewer), stratified by task type ([`envs::alfred::sample`]); an
/// episode's place in the draw is hashed from its task and annotation.
fn stratified(all: Vec<Episode>, n: usize, seed: u64) -> Vec<Episode> {
    let keep = envs::alfred::sample::stratified(
        &all,
        n,
        seed,
        |e| e.trajectory.task_type.clone().unwrap_or_default(),
        |e| {
            let mut name = e.trajectory.task.as_bytes().to_vec();
            name.extend_from_slice(&e.repeat_idx.to_le_bytes());
            name
        },
    );
    all.into_iter()
        .zip(keep)
        .filter(|(_, k)| *k)
        .map(|(e, _)| e)
        .collect()
}

/// The episodes of `data` that `selection` covers, in the file's order.
pub fn selected_episodes(data: &Path, selection: &Selection) -> Result<Vec<Episode>> {
    let records = read_records(data).with_context(|| format!("reading {}", data.display()))?;
    let trajectories = records
        .iter()
        .map(|r| r.parse().map(std::sync::Arc::new))
        .collect::<envs::Result<Vec<_>>>()
        .with_context(|| format!("parsing {}", data.display()))?;
    Ok(selection.select(episodes(&trajectories, None)))
}
