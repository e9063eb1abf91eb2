//! Which episodes of a data file a run covers: the first N, a sample stratified by task type,
//! a shard.

use std::collections::BTreeMap;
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

/// `n` of `all` (or all, if fewer), each task type given its share by largest remainder; within
/// a type the episodes with the smallest seeded hash of (task, annotation) are drawn.
fn stratified(all: Vec<Episode>, n: usize, seed: u64) -> Vec<Episode> {
    if n >= all.len() {
        return all;
    }
    let kind = |e: &Episode| e.trajectory.task_type.clone().unwrap_or_default();
    let mut by_type: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (i, e) in all.iter().enumerate() {
        by_type.entry(kind(e)).or_default().push(i);
    }
    let total = all.len();
    let mut quota: Vec<(String, usize, usize)> = by_type
        .iter()
        .map(|(t, v)| (t.clone(), v.len() * n / total, v.len() * n % total))
        .collect();
    let mut left = n - quota.iter().map(|q| q.1).sum::<usize>();
    // Largest remainders first; ties by name, so the draw is reproducible.
    let mut order: Vec<usize> = (0..quota.len()).collect();
    order.sort_by(|&a, &b| {
        quota[b]
            .2
            .cmp(&quota[a].2)
            .then(quota[a].0.cmp(&quota[b].0))
    });
    for k in order {
        if left == 0 {
            break;
        }
        quota[k].1 += 1;
        left -= 1;
    }
    let mut keep = vec![false; total];
    for (t, q, _) in &quota {
        let mut members = by_type[t].clone();
        members.sort_by_key(|&i| draw(seed, &all[i]));
        for &i in members.iter().take(*q) {
            keep[i] = true;
        }
    }
    all.into_iter()
        .zip(keep)
        .filter(|(_, k)| *k)
        .map(|(e, _)| e)
        .collect()
}

/// A seeded hash of an episode (splitmix64 over FNV of its name): its place in the draw.
fn draw(seed: u64, e: &Episode) -> u64 {
    let mut fnv = envs::files::Fnv::new();
    fnv.eat(e.trajectory.task.as_bytes());
    fnv.eat(&e.repeat_idx.to_le_bytes());
    let mut z = fnv.value() ^ seed.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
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
