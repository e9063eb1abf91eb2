//! ALFRED evaluation runs: episodes in parallel workers, each finished episode appended to a
//! results file at once (a killed run resumes where it stopped), shards that merge, and the
//! summary of SR, GC, PLW-SR, PLW-GC and dynamic HLP, overall and per task type.

use std::collections::{BTreeMap, BTreeSet, HashSet};
use std::io::Write;
use std::path::Path;
use std::sync::Mutex;

use anyhow::{bail, Context, Result};
use envs::alfred::{episodes, read_records, Constants, Episode, Layouts, Metrics};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::episode::{run_episode, EpisodeResult, LoopOptions, Planner};

/// The first line of a results file: what produced it, its identity. Resuming demands the same
/// identity; merging, the same but for the shard.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub format: String,
    /// The episodes file, its canonical path (format 1: as given).
    pub data: String,
    /// [`envs::files::digest`] of the episodes (absent in format 1).
    #[serde(default)]
    pub data_digest: String,
    /// `oracle` or `scene-llm` (format 1: `scene-llm (checkpoint)`).
    pub planner: String,
    /// The model's checkpoint folder, canonical.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<String>,
    /// The digest of the checkpoint's weights, tokenizer and settings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint_digest: Option<String>,
    pub options: LoopOptions,
    /// `builtin-rays`, `builtin-rendered`, `builtin-geometric` or `thor`; `builtin` in files
    /// written before the visibility rule was recorded (and before the bridge existed).
    #[serde(default = "builtin")]
    pub env: String,
    /// `--shard i/n`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<(usize, usize)>,
    /// `--sample N --seed S`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sample: Option<(usize, u64)>,
    /// `--episodes N` (format 3 on): with the rest, which episodes the run covers, so `merge`
    /// can name those missing. A resumed run may change it (and rewrites the header).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes: Option<usize>,
}

fn builtin() -> String {
    "builtin".into()
}

pub const FORMAT: &str = "scene-llm-eval-3";
/// Results files before their header held `--episodes`: resumed (their header then becomes
/// format 3) and merged, but `merge` cannot tell which of their episodes are missing.
pub const FORMAT_2: &str = "scene-llm-eval-2";
/// Results files before their header held digests: still read and merged, not resumed.
pub const FORMAT_1: &str = "scene-llm-eval-1";

impl Header {
    /// The identity of a run: canonical paths and digests of its episodes and checkpoint.
    pub fn of_run(run: &EvalRun<'_>) -> Result<Header> {
        let canonical = |p: &Path| {
            std::fs::canonicalize(p)
                .map(|c| c.display().to_string())
                .with_context(|| format!("reading {}", p.display()))
        };
        let (checkpoint, checkpoint_digest) = match run.checkpoint {
            Some(dir) => (Some(canonical(dir)?), Some(checkpoint_digest(dir)?)),
            None => (None, None),
        };
        Ok(Header {
            format: FORMAT.into(),
            data: canonical(run.data)?,
            data_digest: envs::files::digest(run.data)
                .with_context(|| format!("reading {}", run.data.display()))?,
            planner: run.planner_name.clone(),
            checkpoint,
            checkpoint_digest,
            options: run.options,
            env: run.backend.name().into(),
            shard: run.selection.shard,
            sample: run.selection.sample.map(|n| (n, run.selection.seed)),
            episodes: run.selection.first,
        })
    }

    /// Each setting in which `other` (this run) differs from `self` (`theirs`: "in the file",
    /// "there"), in words.
    pub fn differences(&self, other: &Header, with_shard: bool, theirs: &str) -> Vec<String> {
        let mut out = Vec::new();
        let mut differ = |what: &str, file: String, run: String| {
            if file != run {
                out.push(format!("{what}: {run} here, {file} {theirs}"));
            }
        };
        let on = |b: bool| if b { "on" } else { "off" }.to_string();
        differ("the episodes", self.data.clone(), other.data.clone());
        if self.data == other.data {
            differ(
                "the episodes' content (digest)",
                self.data_digest.clone(),
                other.data_digest.clone(),
            );
        }
        differ("the planner", self.planner.clone(), other.planner.clone());
        let none = || "none".to_string();
        differ(
            "the checkpoint",
            self.checkpoint.clone().unwrap_or_else(none),
            other.checkpoint.clone().unwrap_or_else(none),
        );
        if self.checkpoint == other.checkpoint {
            differ(
                "the checkpoint's weights (digest)",
                self.checkpoint_digest.clone().unwrap_or_else(none),
                other.checkpoint_digest.clone().unwrap_or_else(none),
            );
        }
        differ(
            "the egocentric update (--no-egocentric-update turns it off)",
            on(self.options.egocentric_update),
            on(other.options.egocentric_update),
        );
        differ(
            "the scene update (--no-scene-update turns it off)",
            on(self.options.scene_update),
            on(other.options.scene_update),
        );
        differ(
            "the goal constraint (--no-goal-constraint turns it off)",
            on(self.options.goal_constraint),
            on(other.options.goal_constraint),
        );
        let limits = |o: &LoopOptions| {
            format!(
                "{} steps, {} failed actions",
                o.limits.max_steps, o.limits.max_fails
            )
        };
        differ(
            "the episode limits",
            limits(&self.options),
            limits(&other.options),
        );
        differ(
            "the environment (--env, --visibility)",
            self.env.clone(),
            other.env.clone(),
        );
        if with_shard {
            let shard = |s: Option<(usize, usize)>| {
                s.map_or_else(|| "no shard".to_string(), |(i, n)| format!("{i}/{n}"))
            };
            differ("--shard", shard(self.shard), shard(other.shard));
        }
        let sample = |s: Option<(usize, u64)>| {
            s.map_or_else(
                || "no sample".to_string(),
                |(n, seed)| format!("--sample {n} --seed {seed}"),
            )
        };
        differ("the sample", sample(self.sample), sample(other.sample));
        out
    }
}

/// The digest of the files a checkpoint's planner reads (its `.json` and `.safetensors`, its
/// adapter's; a pretrained base is named by SHA-256 in `state.json`).
fn checkpoint_digest(dir: &Path) -> Result<String> {
    let at = planner::train::Trainer::checkpoint_files(dir)?;
    let mut files: Vec<std::path::PathBuf> = Vec::new();
    // The adapter folder too: a LoRA checkpoint's trained weights are there.
    for folder in [at.clone(), at.join(planner::train::ADAPTER)] {
        if !folder.is_dir() {
            continue;
        }
        files.extend(
            std::fs::read_dir(&folder)
                .with_context(|| format!("reading {}", folder.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.is_file()
                        && p.extension()
                            .is_some_and(|x| x == "json" || x == "safetensors")
                }),
        );
    }
    files.sort();
    envs::files::digest_files(&files).with_context(|| format!("reading {}", at.display()))
}

/// A results file: its header and the episodes finished so far.
pub struct Results {
    pub header: Header,
    /// Each episode once: of an episode written twice (an errored one run again by
    /// `--resume`), the last line.
    pub episodes: Vec<EpisodeResult>,
    /// Bytes of the complete lines: a resumed run cuts the file to this length.
    pub complete_len: u64,
    /// Lines that repeated an episode already read (dropped).
    pub duplicates: usize,
}

/// Longest line a results file may hold (an episode result is a few kB).
pub const MAX_LINE_BYTES: usize = 1 << 20;

/// Read a results file. A last line cut short by a kill (no newline) is dropped; any other
/// unreadable line, a line longer than [`MAX_LINE_BYTES`], or a file that is not a results
/// file, is an error.
pub fn read_results(path: &Path) -> Result<Results> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut reader = std::io::BufReader::new(file);
    let mut lines = Vec::new();
    let mut complete_len = 0u64;
    loop {
        let line = match envs::files::read_line_bounded(&mut reader, MAX_LINE_BYTES) {
            Ok(Some(l)) => l,
            Ok(None) => break,
            Err(e) if e.kind() == std::io::ErrorKind::InvalidData => bail!(
                "{}: line {} is longer than {MAX_LINE_BYTES} bytes; not a results file",
                path.display(),
                lines.len() + 1
            ),
            Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
        };
        let n = line.len();
        if line.ends_with(b"\n") {
            complete_len += n as u64;
            let text = String::from_utf8(line).with_context(|| {
                format!("{}: line {} is not UTF-8", path.display(), lines.len() + 1)
            })?;
            lines.push(text);
        }
    }
    let Some(first) = lines.first() else {
        bail!("{}: empty, not a scene-llm results file", path.display());
    };
    let header: Header = serde_json::from_str(first)
        .ok()
        .filter(|h: &Header| [FORMAT, FORMAT_2, FORMAT_1].contains(&h.format.as_str()))
        .with_context(|| {
            format!(
                "{}: line 1 is not a {FORMAT} header; refusing to resume or merge a foreign file",
                path.display()
            )
        })?;
    let episodes = lines[1..]
        .iter()
        .enumerate()
        .map(|(i, l)| {
            serde_json::from_str(l).with_context(|| {
                format!(
                    "{}: line {} is not an episode result",
                    path.display(),
                    i + 2
                )
            })
        })
        .collect::<Result<Vec<EpisodeResult>>>()?;
    let all = episodes.len();
    let mut at: std::collections::HashMap<(String, usize), usize> =
        std::collections::HashMap::new();
    let mut kept: Vec<EpisodeResult> = Vec::new();
    for e in episodes {
        match at.get(&(e.task.clone(), e.repeat_idx)) {
            Some(&i) => kept[i] = e,
            None => {
                at.insert((e.task.clone(), e.repeat_idx), kept.len());
                kept.push(e);
            }
        }
    }
    let episodes = kept;
    Ok(Results {
        header,
        duplicates: all - episodes.len(),
        episodes,
        complete_len,
    })
}

/// The summary `scene-llm eval --json` and `merge --json` write (the shape `plan --json`
/// shares: README's "Summaries").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// `eval` (dynamic scores; `merge` writes the same); empty inside `by_task_type`.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub command: String,
    /// `scene-llm` or `oracle`; empty inside `by_task_type`.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub planner: String,
    /// The model's checkpoint folder, canonical.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<String>,
    pub episodes: usize,
    pub success_rate: f64,
    pub goal_condition_rate: f64,
    pub plw_success_rate: f64,
    pub plw_goal_condition_rate: f64,
    /// Dynamic HLP, low end: the executed plan is exactly the ground truth.
    pub hlp_accuracy: f64,
    /// Dynamic HLP, high end: the completed steps are the ground truth or a prefix of it.
    #[serde(default)]
    pub hlp_prefix_accuracy: f64,
    /// The pursued plan names the task's parameters (object, destination, movable, lamp).
    #[serde(default)]
    pub parameters_accuracy: f64,
    /// Episodes that ended in an error of the run (counted as failures above; `--resume`
    /// runs them again).
    #[serde(default)]
    pub errors: usize,
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub by_task_type: BTreeMap<String, Summary>,
    /// `merge --force`: what the merged files left out of the run or held twice, so a
    /// summary of fewer episodes says so.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub merge_problems: Vec<String>,
}

impl Summary {
    pub fn of(results: &[EpisodeResult]) -> Summary {
        let mut by: BTreeMap<String, Vec<EpisodeResult>> = BTreeMap::new();
        for r in results {
            by.entry(r.task_type.clone()).or_default().push(r.clone());
        }
        let mut s = Summary::flat(results);
        s.by_task_type = by
            .into_iter()
            .map(|(k, v)| (k, Summary::flat(&v)))
            .collect();
        s
    }

    fn flat(results: &[EpisodeResult]) -> Summary {
        let scores: Vec<_> = results.iter().map(EpisodeResult::score).collect();
        let m = Metrics::of(&scores);
        let share = |f: fn(&EpisodeResult) -> bool| {
            results.iter().filter(|r| f(r)).count() as f64 / results.len().max(1) as f64
        };
        Summary {
            command: String::new(),
            planner: String::new(),
            checkpoint: None,
            episodes: m.episodes,
            success_rate: m.success_rate,
            goal_condition_rate: m.goal_condition_rate,
            plw_success_rate: m.plw_success_rate,
            plw_goal_condition_rate: m.plw_goal_condition_rate,
            hlp_accuracy: share(|r| r.plan_match),
            hlp_prefix_accuracy: share(|r| r.plan_prefix_match),
            parameters_accuracy: share(|r| r.parameters_match),
            errors: results.iter().filter(|r| r.is_error()).count(),
            by_task_type: BTreeMap::new(),
            merge_problems: Vec::new(),
        }
    }

    pub fn print(&self) {
        let row = |name: &str, s: &Summary| {
            println!(
                "{name:<36} {:>5}  SR {:6.2}  GC {:6.2}  PLW-SR {:6.2}  PLW-GC {:6.2}  \
                 HLP {:6.2}–{:6.2}  params {:6.2}",
                s.episodes,
                100.0 * s.success_rate,
                100.0 * s.goal_condition_rate,
                100.0 * s.plw_success_rate,
                100.0 * s.plw_goal_condition_rate,
                100.0 * s.hlp_accuracy,
                100.0 * s.hlp_prefix_accuracy,
                100.0 * s.parameters_accuracy
            )
        };
        row("all", self);
        if self.errors > 0 {
            println!(
                "{} episodes ended in an error of the run (counted as failures; --resume runs \
                 them again)",
                self.errors
            );
        }
        for (k, s) in &self.by_task_type {
            row(&format!("  {k}"), s);
        }
    }
}

/// What to evaluate.
pub struct EvalRun<'a> {
    pub data: &'a Path,
    pub layouts: std::sync::Arc<Layouts>,
    pub constants: std::sync::Arc<Constants>,
    pub planner: Planner<'a>,
    /// `scene-llm` or `oracle`.
    pub planner_name: String,
    /// The model's checkpoint folder (with a model planner).
    pub checkpoint: Option<&'a Path>,
    /// How the episodes were chosen: its shard and sample are part of the run's identity.
    pub selection: Selection,
    pub options: LoopOptions,
    /// Where episodes run; each worker opens its own environment.
    pub backend: crate::backend::Backend,
    /// The episodes of this run ([`selected_episodes`]); those already in a resumed file are
    /// skipped.
    pub episodes: Vec<Episode>,
    pub workers: usize,
    pub results: &'a Path,
    pub resume: bool,
    /// With `resume`: keep episodes that ended in an error instead of running them again.
    pub keep_errors: bool,
    /// Write each episode's step log into this folder.
    pub logs: Option<&'a Path>,
    /// Called after each finished episode (progress bars).
    pub on_episode: &'a (dyn Fn(&EpisodeResult) + Sync),
}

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

/// Run (or resume) an evaluation; returns every result in the file, how many were there
/// before, and the run's header.
pub fn evaluate(run: &EvalRun<'_>) -> Result<(Vec<EpisodeResult>, usize, Header)> {
    let header = Header::of_run(run)?;
    let mut finished: Vec<EpisodeResult> = Vec::new();
    // One writer per results file for the whole run.
    let _lock = crate::files::lock_for_writing(run.results)?;
    if run.results.exists() && run.resume {
        let prior = read_results(run.results)?;
        if prior.header.format != FORMAT && prior.header.format != FORMAT_2 {
            bail!(
                "{} was written by an older scene-llm ({}), whose header cannot show that the \
                 episodes and checkpoint are the same; start a new --results file",
                run.results.display(),
                prior.header.format
            );
        }
        let differ = prior.header.differences(&header, true, "in the file");
        if !differ.is_empty() {
            bail!(
                "{} was written by another run; refusing to resume it. It differs in {}",
                run.results.display(),
                differ.join("; ")
            );
        }
        finished = prior.episodes;
        if !run.keep_errors {
            finished.retain(|r| !r.is_error());
        }
        if prior.header.format != header.format || prior.header.episodes != header.episodes {
            // A new header (format 3, or another --episodes) over the same complete lines,
            // replaced whole: a kill leaves the old file or the new one.
            let bytes = std::fs::read(run.results)
                .with_context(|| format!("reading {}", run.results.display()))?;
            let body = bytes
                .get(..prior.complete_len as usize)
                .and_then(|b| b.iter().position(|&c| c == b'\n').map(|i| &b[i + 1..]))
                .unwrap_or_default();
            let mut text = (serde_json::to_string(&header)? + "\n").into_bytes();
            text.extend_from_slice(body);
            crate::files::write_atomic(run.results, &text)?;
        } else {
            // Cut a line left short by a kill, so appends start on a fresh line; the complete
            // lines are never rewritten, so a kill here loses nothing.
            let f = std::fs::OpenOptions::new()
                .write(true)
                .open(run.results)
                .with_context(|| format!("opening {}", run.results.display()))?;
            if f.metadata()?.len() != prior.complete_len {
                f.set_len(prior.complete_len)
                    .and_then(|()| f.sync_all())
                    .with_context(|| format!("cutting {}", run.results.display()))?;
            }
        }
    } else if run.results.exists() {
        bail!(
            "{} exists; pass --resume to continue it or choose another --results",
            run.results.display()
        );
    } else {
        if let Some(dir) = run.results.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        crate::files::write_atomic(
            run.results,
            (serde_json::to_string(&header)? + "\n").as_bytes(),
        )?;
    }
    let done: HashSet<(String, usize)> = finished
        .iter()
        .map(|r| (r.task.clone(), r.repeat_idx))
        .collect();
    let todo: Vec<&Episode> = run
        .episodes
        .iter()
        .filter(|e| !done.contains(&(e.trajectory.task.clone(), e.repeat_idx)))
        .collect();
    let skipped = finished.len();
    // Results keep the last line of an episode: a re-run replaces its errored line.
    if let Some(dir) = run.logs {
        claim_logs(dir, &header, run.resume)?;
    }
    let file = Mutex::new(
        std::fs::OpenOptions::new()
            .append(true)
            .open(run.results)
            .with_context(|| format!("appending to {}", run.results.display()))?,
    );
    let new: Mutex<Vec<EpisodeResult>> = Mutex::new(Vec::new());
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(run.workers.max(1))
        .build()?;
    let outcome = pool.install(|| {
        todo.par_iter().try_for_each_init(
            || run.backend.open(&run.layouts, &run.constants),
            |env, episode| -> Result<()> {
                // Ctrl-C: no new episode starts; those running finish and are kept.
                if crate::interrupt::requested() {
                    return Err(anyhow::Error::new(Stop));
                }
                let env = match env {
                    Ok(env) => env,
                    Err(e) => bail!("cannot open the {} environment: {e:#}", run.backend.name()),
                };
                // A broken episode is recorded as failed with its reason; the run goes on.
                let (result, records) = match run_episode(
                    &mut **env,
                    episode,
                    &run.constants,
                    &run.planner,
                    &run.options,
                ) {
                    Ok(r) => r,
                    Err(e) => (
                        EpisodeResult::errored(episode, &run.constants, format!("{e:#}")),
                        Vec::new(),
                    ),
                };
                // A log that cannot be written (a name too long for the file system) fails
                // its episode, not the run.
                let result = match run.logs {
                    Some(dir) => {
                        let path =
                            crate::episode_log::log_path(dir, &result.task, result.repeat_idx);
                        match crate::episode_log::write_log(
                            &path,
                            run.data,
                            &run.planner_name,
                            &records,
                            &result,
                        ) {
                            Ok(()) => result,
                            // A full disk stops the run: every later write would fail too.
                            Err(e) if disk_full(&e) => return Err(e),
                            Err(e) => EpisodeResult::errored(
                                episode,
                                &run.constants,
                                format!("writing its log: {e:#}"),
                            ),
                        }
                    }
                    None => result,
                };
                let line = serde_json::to_string(&result)? + "\n";
                {
                    let mut f = file
                        .lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner);
                    f.write_all(line.as_bytes())
                        .and_then(|()| f.flush())
                        .with_context(|| format!("appending to {}", run.results.display()))?;
                }
                (run.on_episode)(&result);
                new.lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner)
                    .push(result);
                Ok(())
            },
        )
    });
    let new = new
        .into_inner()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if let Err(e) = outcome {
        if e.downcast_ref::<Stop>().is_some() {
            bail!(crate::interrupt::Interrupted {
                kept: format!(
                    "{} of {} episodes are in {}",
                    finished.len() + new.len(),
                    finished.len() + todo.len(),
                    run.results.display()
                ),
                resume: crate::interrupt::command_line(Some("--resume")),
            });
        }
        return Err(e);
    }
    finished.extend(new);
    // A stable order, whatever order the workers finished in.
    finished.sort_by(|a, b| (&a.task, a.repeat_idx).cmp(&(&b.task, b.repeat_idx)));
    Ok((finished, skipped, header))
}

/// A worker's answer to Ctrl-C (see [`crate::interrupt`]).
#[derive(Debug)]
struct Stop;

impl std::fmt::Display for Stop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("stopped by Ctrl-C")
    }
}

impl std::error::Error for Stop {}

/// The file in a `--logs` folder that names the run whose logs it holds.
pub const LOGS_RUN: &str = "run.json";

/// Make `dir` this run's logs folder: a fresh run needs a folder without logs; a resumed one,
/// the folder its run started (same identity in `run.json`). Logs of another run are never
/// overwritten.
fn claim_logs(dir: &Path, header: &Header, resume: bool) -> Result<()> {
    let marker = dir.join(LOGS_RUN);
    if marker.exists() {
        let text = std::fs::read_to_string(&marker)
            .with_context(|| format!("reading {}", marker.display()))?;
        let theirs: Header = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a scene-llm run header", marker.display()))?;
        let differ = theirs.differences(header, true, "there");
        if !differ.is_empty() {
            bail!(
                "--logs {} holds the logs of another run, which differs in {}; choose another \
                 --logs folder",
                dir.display(),
                differ.join("; ")
            );
        }
        if !resume {
            bail!(
                "--logs {} holds the logs of an earlier run like this one; pass --resume with \
                 its --results, or choose another --logs folder",
                dir.display()
            );
        }
        return Ok(());
    }
    if dir.exists() {
        let has_logs = std::fs::read_dir(dir)
            .with_context(|| format!("reading {}", dir.display()))?
            .filter_map(|e| e.ok())
            .any(|e| e.path().extension().is_some_and(|x| x == "jsonl"));
        if has_logs {
            bail!(
                "--logs {} holds episode logs without a {LOGS_RUN} (an earlier scene-llm's run); \
                 choose another --logs folder",
                dir.display()
            );
        }
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    crate::files::write_atomic(
        &marker,
        (serde_json::to_string_pretty(header)? + "\n").as_bytes(),
    )?;
    Ok(())
}

/// Whether an error comes from a full disk (or quota), which no later episode can escape.
fn disk_full(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>().is_some_and(|io| {
            matches!(
                io.kind(),
                std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded
            )
        })
    })
}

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

/// What `files` (one run's, headers agreeing) repeat and leave out of the run their header
/// describes: the problems in words, and why the missing ones could not be checked, if so.
fn coverage(files: &[(&Path, Results)], header: &Header) -> Result<(Vec<String>, Option<String>)> {
    let name = |task: &str, r: usize| format!("{task}#{r}");
    let mut problems = Vec::new();
    // Episodes in two files (the same shard twice, or files of overlapping selections).
    let mut holder: std::collections::HashMap<(String, usize), usize> =
        std::collections::HashMap::new();
    let mut twice: BTreeMap<(usize, usize), Vec<String>> = BTreeMap::new();
    for (k, (_, r)) in files.iter().enumerate() {
        for e in &r.episodes {
            let key = (e.task.clone(), e.repeat_idx);
            match holder.get(&key) {
                Some(&j) => twice.entry((j, k)).or_default().push(name(&key.0, key.1)),
                None => {
                    holder.insert(key, k);
                }
            }
        }
    }
    for ((a, b), names) in &twice {
        problems.push(format!(
            "{} and {} overlap in {} episodes: {}",
            files[*a].0.display(),
            files[*b].0.display(),
            names.len(),
            few(names)
        ));
    }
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
        problems.push(format!(
            "the files split the run in different ways: --shard {}{}",
            ways.join(" and --shard "),
            if whole.is_empty() {
                String::new()
            } else {
                format!(", and no shard in {}", whole.join(", "))
            }
        ));
        return Ok((problems, None));
    }
    if header.format != FORMAT {
        return Ok((
            problems,
            Some(format!(
                "{} headers do not record --episodes",
                header.format
            )),
        ));
    }
    let data = Path::new(&header.data);
    match envs::files::digest(data) {
        Ok(d) if d == header.data_digest => {}
        Ok(_) => {
            return Ok((
                problems,
                Some(format!("{} has changed since the run", data.display())),
            ))
        }
        Err(_) => return Ok((problems, Some(format!("{} cannot be read", data.display())))),
    }
    let selection = Selection {
        first: header.episodes,
        sample: header.sample.map(|(n, _)| n),
        seed: header.sample.map_or(0, |(_, s)| s),
        shard: None,
    };
    let wanted = selected_episodes(data, &selection)?;
    let n = shards.first().copied().unwrap_or(1);
    for i in 0..n {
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
            problems.push(format!(
                "{shard}: no file (its {} episodes are missing)",
                want.len()
            ));
            continue;
        }
        let have: HashSet<(&str, usize)> = mine
            .iter()
            .flat_map(|(_, r)| r.episodes.iter().map(|e| (e.task.as_str(), e.repeat_idx)))
            .collect();
        let missing: Vec<String> = want
            .iter()
            .filter(|e| !have.contains(&(e.trajectory.task.as_str(), e.repeat_idx)))
            .map(|e| name(&e.trajectory.task, e.repeat_idx))
            .collect();
        if !missing.is_empty() {
            let paths: Vec<String> = mine.iter().map(|(p, _)| p.display().to_string()).collect();
            problems.push(format!(
                "{shard} ({}) holds {} of its {} episodes; missing: {}",
                paths.join(", "),
                want.len() - missing.len(),
                want.len(),
                few(&missing)
            ));
        }
    }
    Ok((problems, None))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A results file written before the goal constraint existed was decoded without it: it
    /// reads as off, and a run with it is named another run.
    #[test]
    fn a_header_from_before_the_goal_constraint_reads_as_without_it() {
        let old = r#"{"format":"scene-llm-eval-3","data":"/d/valid_seen.jsonl.gz","data_digest":"9df31f88afc1a7c0","planner":"scene-llm","checkpoint":"/m","checkpoint_digest":"8167e671f4f30149","options":{"egocentric_update":true,"scene_update":true,"limits":{"max_steps":1000,"max_fails":10}},"env":"builtin"}"#;
        let file: Header = serde_json::from_str(old).unwrap();
        assert!(!file.options.goal_constraint);
        let mut now = file.clone();
        now.options = LoopOptions::default();
        assert!(now.options.goal_constraint);
        let said = file.differences(&now, true, "in the file");
        assert_eq!(said.len(), 1, "{said:?}");
        assert!(
            said[0].starts_with(
                "the goal constraint (--no-goal-constraint turns it off): on here, off in the file"
            ),
            "{said:?}"
        );
        now.options.goal_constraint = false;
        assert!(file.differences(&now, true, "in the file").is_empty());
    }
}
