//! Running an evaluation: the episodes not yet in the results file, in parallel workers, each
//! result appended as it finishes. Ctrl-C, a full disk or an environment that will not open
//! stops the run; an episode's own failure is recorded in its result, and the run goes on.

use std::collections::HashSet;
use std::io::Write;
use std::path::Path;
use std::sync::Mutex;

use anyhow::{bail, Context, Result};
use envs::alfred::{Constants, Episode, Layouts};
use envs::Env;
use rayon::prelude::*;

use super::results_file::start_results;
use super::{Header, Selection};
use crate::episode::{run_episode, EpisodeResult, LoopOptions, Planner};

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
    /// The checkpoint whose goal parser decoding keeps to (`--goal-parser-from`).
    pub goal_parser_from: Option<&'a Path>,
    /// How the episodes were chosen: its shard and sample are part of the run's identity.
    pub selection: Selection,
    pub options: LoopOptions,
    /// Where episodes run; each worker opens its own environment.
    pub backend: crate::backend::Backend,
    /// The episodes of this run ([`super::selected_episodes`]); those already in a resumed file are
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

/// Run (or resume) an evaluation; returns every result in the file, how many were there
/// before, and the run's header.
pub fn evaluate(run: &EvalRun<'_>) -> Result<(Vec<EpisodeResult>, usize, Header)> {
    let header = Header::of_run(run)?;
    // One writer per results file for the whole run.
    let _lock = crate::files::lock_for_writing(run.results)?;
    let mut finished = start_results(run.results, &header, run.resume, run.keep_errors)?;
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
    let new = run_workers(run, &todo, skipped)?;
    finished.extend(new);
    // A stable order, whatever order the workers finished in.
    finished.sort_by(|a, b| (&a.task, a.repeat_idx).cmp(&(&b.task, b.repeat_idx)));
    Ok((finished, skipped, header))
}

/// Run `todo` in `run.workers` parallel workers, each result appended to the results file as it
/// finishes; returns the new results. A Ctrl-C ends it as [`crate::interrupt::Interrupted`],
/// saying how much of the run (`skipped` episodes already in the file) the file now holds.
fn run_workers(run: &EvalRun<'_>, todo: &[&Episode], skipped: usize) -> Result<Vec<EpisodeResult>> {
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
                let result = run_one(run, &mut **env, episode)?;
                append(run, &file, &result)?;
                (run.on_episode)(&result);
                envs::sync::lock(&new).push(result);
                Ok(())
            },
        )
    });
    let new = envs::sync::into_inner(new);
    if let Err(e) = outcome {
        if e.downcast_ref::<Stop>().is_some() {
            bail!(crate::interrupt::Interrupted {
                kept: format!(
                    "{} of {} episodes are in {}",
                    skipped + new.len(),
                    skipped + todo.len(),
                    run.results.display()
                ),
                resume: crate::interrupt::command_line(Some("--resume")),
            });
        }
        return Err(e);
    }
    Ok(new)
}

/// One episode in `env`, and its log when the run writes logs. Only a full disk fails the run:
/// any other failure is recorded as the episode's, so the run goes on.
fn run_one(
    run: &EvalRun<'_>,
    env: &mut (dyn Env + Send),
    episode: &Episode,
) -> Result<EpisodeResult> {
    // A broken episode is recorded as failed with its reason; the run goes on.
    let (result, records) =
        match run_episode(env, episode, &run.constants, &run.planner, &run.options) {
            Ok(r) => r,
            Err(e) => (
                EpisodeResult::errored(episode, &run.constants, format!("{e:#}")),
                Vec::new(),
            ),
        };
    // A log that cannot be written (a name too long for the file system) fails its episode,
    // not the run.
    let Some(dir) = run.logs else {
        return Ok(result);
    };
    let path = crate::episode_log::log_path(dir, &result.task, result.repeat_idx);
    match crate::episode_log::write_log(&path, run.data, &run.planner_name, &records, &result) {
        Ok(()) => Ok(result),
        // A full disk stops the run: every later write would fail too.
        Err(e) if disk_full(&e) => Err(e),
        Err(e) => Ok(EpisodeResult::errored(
            episode,
            &run.constants,
            format!("writing its log: {e:#}"),
        )),
    }
}

/// Append a result's line to the results file the workers share, flushed at once so that a
/// killed run keeps it.
fn append(run: &EvalRun<'_>, file: &Mutex<std::fs::File>, result: &EpisodeResult) -> Result<()> {
    let line = serde_json::to_string(result)? + "\n";
    let mut f = envs::sync::lock(file);
    f.write_all(line.as_bytes())
        .and_then(|()| f.flush())
        .with_context(|| format!("appending to {}", run.results.display()))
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
