//! ALFRED evaluation runs: episodes in parallel workers, each finished episode appended to a
//! results file at once (a killed run resumes where it stopped), shards that merge, and the
//! summary of SR, GC, PLW-SR, PLW-GC and dynamic HLP, overall and per task type.

use std::collections::{BTreeMap, HashSet};
use std::io::Write;
use std::path::Path;
use std::sync::Mutex;

use anyhow::{bail, Context, Result};
use envs::alfred::{episodes, read_records, Constants, Episode, Layouts, Metrics};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::episode::{run_episode, EpisodeResult, LoopOptions, Planner};

/// The first line of a results file: what produced it. Resuming or merging demands a match.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub format: String,
    /// The episodes file, as given.
    pub data: String,
    /// `oracle` or `scene-llm (checkpoint)`.
    pub planner: String,
    pub options: LoopOptions,
    /// `builtin` or `thor` (files from before the bridge ran on the built-in simulator).
    #[serde(default = "builtin")]
    pub env: String,
}

fn builtin() -> String {
    "builtin".into()
}

pub const FORMAT: &str = "scene-llm-eval-1";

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
        .filter(|h: &Header| h.format == FORMAT)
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

/// The summary `scene-llm eval --json` writes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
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
    pub planner_name: String,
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

/// The episodes a run covers, in order: the first `limit`, then, with a shard (i, n), those
/// whose index ≡ i (mod n).
pub fn selected_episodes(
    data: &Path,
    limit: Option<usize>,
    shard: Option<(usize, usize)>,
) -> Result<Vec<Episode>> {
    let records = read_records(data).with_context(|| format!("reading {}", data.display()))?;
    let trajectories = records
        .iter()
        .map(|r| r.parse().map(std::sync::Arc::new))
        .collect::<envs::Result<Vec<_>>>()
        .with_context(|| format!("parsing {}", data.display()))?;
    let mut all = episodes(&trajectories, None);
    if let Some(n) = limit {
        all.truncate(n);
    }
    Ok(match shard {
        Some((i, n)) => all
            .into_iter()
            .enumerate()
            .filter(|(k, _)| k % n == i)
            .map(|(_, e)| e)
            .collect(),
        None => all,
    })
}

/// Run (or resume) an evaluation; returns every result in the file.
pub fn evaluate(run: &EvalRun<'_>) -> Result<(Vec<EpisodeResult>, usize)> {
    let header = Header {
        format: FORMAT.into(),
        data: run.data.display().to_string(),
        planner: run.planner_name.clone(),
        options: run.options,
        env: run.backend.name().into(),
    };
    let mut finished: Vec<EpisodeResult> = Vec::new();
    // One writer per results file for the whole run.
    let _lock = crate::files::lock_for_writing(run.results)?;
    if run.results.exists() && run.resume {
        let prior = read_results(run.results)?;
        if prior.header != header {
            bail!(
                "{} was written by another run ({} with {:?} on {}, env {}); refusing to resume it",
                run.results.display(),
                prior.header.planner,
                prior.header.options,
                prior.header.data,
                prior.header.env
            );
        }
        finished = prior.episodes;
        if !run.keep_errors {
            finished.retain(|r| !r.is_error());
        }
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
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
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
    pool.install(|| {
        todo.par_iter().try_for_each_init(
            || run.backend.open(&run.layouts, &run.constants),
            |env, episode| -> Result<()> {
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
    })?;
    finished.extend(
        new.into_inner()
            .unwrap_or_else(std::sync::PoisonError::into_inner),
    );
    // A stable order, whatever order the workers finished in.
    finished.sort_by(|a, b| (&a.task, a.repeat_idx).cmp(&(&b.task, b.repeat_idx)));
    Ok((finished, skipped))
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

/// Merge shard files that share a header; an episode in two shards is kept once.
pub fn merge(inputs: &[&Path], out: &Path) -> Result<Vec<EpisodeResult>> {
    let mut header: Option<Header> = None;
    let mut seen = HashSet::new();
    let mut all = Vec::new();
    for path in inputs {
        let r = read_results(path)?;
        match &header {
            None => header = Some(r.header.clone()),
            Some(h) if *h != r.header => bail!(
                "{} comes from another run ({} on {}) than {}",
                path.display(),
                r.header.planner,
                r.header.data,
                inputs[0].display()
            ),
            Some(_) => {}
        }
        for e in r.episodes {
            if seen.insert((e.task.clone(), e.repeat_idx)) {
                all.push(e);
            }
        }
    }
    let header = header.context("nothing to merge")?;
    all.sort_by(|a, b| (&a.task, a.repeat_idx).cmp(&(&b.task, b.repeat_idx)));
    // Whole or not at all: `out` may be one of the inputs.
    let _lock = crate::files::lock_for_writing(out)?;
    let mut text = serde_json::to_string(&header)? + "\n";
    for r in &all {
        text.push_str(&serde_json::to_string(r)?);
        text.push('\n');
    }
    crate::files::write_atomic(out, text.as_bytes())?;
    Ok(all)
}
