//! Merging the shard files of one run into one results file, and what the files leave out of
//! the run or hold twice.

use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};
use std::path::Path;

use anyhow::{bail, Context, Result};
use envs::alfred::Episode;

use super::{read_results, selected_episodes, Header, Results, Selection, FORMAT};
use crate::episode::EpisodeResult;

/// A merge: the whole run's header, its episodes, and what the files leave out of the run or
/// hold twice (empty when the files are the whole run, each episode once).
pub struct Merged {
    pub header: Header,
    pub episodes: Vec<EpisodeResult>,
    pub problems: Vec<String>,
    /// Why the files could not be checked for missing episodes (format 2 and older, or the
    /// episodes file is gone or changed).
    pub unchecked: Option<String>,
}

/// Merge shard files of one run (their headers must agree) into `out`. Files that overlap,
/// a shard with no file and a shard short of episodes are named in [`Merged::problems`]; with
/// any, nothing is written unless `force` (an episode in two files is then kept once).
pub fn merge(inputs: &[&Path], out: &Path, force: bool) -> Result<Merged> {
    let mut files: Vec<(&Path, Results)> = Vec::new();
    for &path in inputs {
        let r = read_results(path)?;
        if let Some((first, f)) = files.first() {
            let h = &f.header;
            let mut differ = h.differences(&r.header, false, "there");
            if h.format != r.header.format {
                differ.insert(
                    0,
                    format!("the format: {} here, {} there", r.header.format, h.format),
                );
            }
            if h.episodes != r.header.episodes {
                let n = |e: Option<usize>| e.map_or_else(|| "all".to_string(), |n| n.to_string());
                differ.push(format!(
                    "--episodes: {} here, {} there",
                    n(r.header.episodes),
                    n(h.episodes)
                ));
            }
            if !differ.is_empty() {
                bail!(
                    "{} comes from another run than {}; it differs in {}",
                    path.display(),
                    first.display(),
                    differ.join("; ")
                );
            }
        }
        files.push((path, r));
    }
    let mut header = files
        .first()
        .map(|(_, r)| r.header.clone())
        .context("nothing to merge")?;
    let (problems, unchecked) = coverage(&files, &header)?;
    if !problems.is_empty() && !force {
        bail!(
            "refusing to merge a run with gaps or overlaps (--force merges what there is):\n  {}",
            problems.join("\n  ")
        );
    }
    let mut seen = HashSet::new();
    let mut all = Vec::new();
    for (_, r) in files {
        for e in r.episodes {
            if seen.insert((e.task.clone(), e.repeat_idx)) {
                all.push(e);
            }
        }
    }
    // The merged file is the whole run, not one shard of it.
    header.shard = None;
    all.sort_by(|a, b| (&a.task, a.repeat_idx).cmp(&(&b.task, b.repeat_idx)));
    // Whole or not at all: `out` may be one of the inputs.
    let _lock = crate::files::lock_for_writing(out)?;
    let mut text = serde_json::to_string(&header)? + "\n";
    for r in &all {
        text.push_str(&serde_json::to_string(r)?);
        text.push('\n');
    }
    crate::files::write_atomic(out, text.as_bytes())?;
    Ok(Merged {
        header,
        episodes: all,
        problems,
        unchecked,
    })
}

/// The first few names of a list, and how many more.
fn few(names: &[String]) -> String {
    const SHOWN: usize = 3;
    let mut text = names
        .iter()
        .take(SHOWN)
        .cloned()
        .collect::<Vec<_>>()
        .join(", ");
    if names.len() > SHOWN {
        text.push_str(&format!(" and {} more", names.len() - SHOWN));
    }
    text
}

/// An episode's name in messages.
fn episode_name(task: &str, repeat_idx: usize) -> String {
    format!("{task}#{repeat_idx}")
}

/// What `files` (one run's, headers agreeing) repeat and leave out of the run their header
/// describes: the problems in words, and why the missing ones could not be checked, if so.
fn coverage(files: &[(&Path, Results)], header: &Header) -> Result<(Vec<String>, Option<String>)> {
    let mut problems = overlaps(files);
    let n = match shard_count(files) {
        Ok(n) => n,
        Err(split) => {
            problems.push(split);
            return Ok((problems, None));
        }
    };
    if let Some(why) = unchecked(header) {
        return Ok((problems, Some(why)));
    }
    let selection = Selection {
        first: header.episodes,
        sample: header.sample.map(|(n, _)| n),
        seed: header.sample.map_or(0, |(_, s)| s),
        shard: None,
    };
    let wanted = selected_episodes(Path::new(&header.data), &selection)?;
    problems.extend((0..n).filter_map(|i| shard_gap(files, &wanted, i, n)));
    Ok((problems, None))
}

/// The episodes that two files both hold (the same shard twice, or files of overlapping
/// selections), a problem for each pair of files.
fn overlaps(files: &[(&Path, Results)]) -> Vec<String> {
    let mut holder: HashMap<(String, usize), usize> = HashMap::new();
    let mut twice: BTreeMap<(usize, usize), Vec<String>> = BTreeMap::new();
    for (k, (_, r)) in files.iter().enumerate() {
        for e in &r.episodes {
            let key = (e.task.clone(), e.repeat_idx);
            match holder.get(&key) {
                Some(&j) => twice
                    .entry((j, k))
                    .or_default()
                    .push(episode_name(&key.0, key.1)),
                None => {
                    holder.insert(key, k);
                }
            }
        }
    }
    twice
        .iter()
        .map(|((a, b), names)| {
            format!(
                "{} and {} overlap in {} episodes: {}",
                files[*a].0.display(),
                files[*b].0.display(),
                names.len(),
                few(names)
            )
        })
        .collect()
}

/// How many shards the files split the run into (1 for no shard), or, when they split it in
/// different ways, that problem in words: then no shard can be checked for missing episodes.
fn shard_count(files: &[(&Path, Results)]) -> Result<usize, String> {
    let shards: BTreeSet<usize> = files
        .iter()
        .filter_map(|(_, r)| r.header.shard.map(|(_, n)| n))
        .collect();
    let whole: Vec<String> = files
        .iter()
        .filter(|(_, r)| r.header.shard.is_none())
        .map(|(p, _)| p.display().to_string())
        .collect();
    if shards.len() > 1 || (!shards.is_empty() && !whole.is_empty()) {
        let ways: Vec<String> = shards.iter().map(|n| format!("i/{n}")).collect();
        return Err(format!(
            "the files split the run in different ways: --shard {}{}",
            ways.join(" and --shard "),
            if whole.is_empty() {
                String::new()
            } else {
                format!(", and no shard in {}", whole.join(", "))
            }
        ));
    }
    Ok(shards.first().copied().unwrap_or(1))
}

/// Why the run's episodes cannot be listed again from its header, if so: an older format
/// without `--episodes`, or an episodes file gone or changed since the run.
fn unchecked(header: &Header) -> Option<String> {
    if header.format != FORMAT {
        return Some(format!(
            "{} headers do not record --episodes",
            header.format
        ));
    }
    let data = Path::new(&header.data);
    match envs::files::digest(data) {
        Ok(d) if d == header.data_digest => None,
        Ok(_) => Some(format!("{} has changed since the run", data.display())),
        Err(_) => Some(format!("{} cannot be read", data.display())),
    }
}

/// What shard `i` of `n` (the whole run when `n` is 1) lacks of the episodes it should hold
/// (`wanted` being the run's): no file, or the episodes missing from its files.
fn shard_gap(files: &[(&Path, Results)], wanted: &[Episode], i: usize, n: usize) -> Option<String> {
    let want: Vec<&Episode> = wanted
        .iter()
        .enumerate()
        .filter(|(k, _)| k % n == i)
        .map(|(_, e)| e)
        .collect();
    let mine: Vec<&(&Path, Results)> = files
        .iter()
        .filter(|(_, r)| n == 1 || r.header.shard == Some((i, n)))
        .collect();
    let shard = if n == 1 {
        "the run".to_string()
    } else {
        format!("shard {i}/{n}")
    };
    if mine.is_empty() {
        return Some(format!(
            "{shard}: no file (its {} episodes are missing)",
            want.len()
        ));
    }
    let have: HashSet<(&str, usize)> = mine
        .iter()
        .flat_map(|(_, r)| r.episodes.iter().map(|e| (e.task.as_str(), e.repeat_idx)))
        .collect();
    let missing: Vec<String> = want
        .iter()
        .filter(|e| !have.contains(&(e.trajectory.task.as_str(), e.repeat_idx)))
        .map(|e| episode_name(&e.trajectory.task, e.repeat_idx))
        .collect();
    if missing.is_empty() {
        return None;
    }
    let paths: Vec<String> = mine.iter().map(|(p, _)| p.display().to_string()).collect();
    Some(format!(
        "{shard} ({}) holds {} of its {} episodes; missing: {}",
        paths.join(", "),
        want.len() - missing.len(),
        want.len(),
        few(&missing)
    ))
}
