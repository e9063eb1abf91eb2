//! `scene-llm eval` and `scene-llm merge`.

use std::path::{Path, PathBuf};

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};

use agent::data::{self, StaticData};
use agent::episode::{LoopOptions, Planner};
use agent::eval::{evaluate, merge, EvalRun, Summary};
use agent::planning::ModelPlanner;

/// `--env`: where the episodes run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum EnvKind {
    /// The built-in simulator (no Unity, no GPU).
    Builtin,
    /// AI2-THOR through the ai2thor Python client (needs the `thor` feature).
    Thor,
}

/// The backend `--env`, `--thor-config` and `--thor-executable` select.
pub fn backend(
    kind: EnvKind,
    config: Option<&Path>,
    executable: Option<&Path>,
    visibility: envs::sim::Visibility,
) -> Result<agent::backend::Backend> {
    match kind {
        EnvKind::Builtin => {
            if config.is_some() || executable.is_some() {
                anyhow::bail!("--thor-config and --thor-executable need --env thor");
            }
            Ok(agent::backend::Backend::Builtin(visibility))
        }
        #[cfg(feature = "thor")]
        EnvKind::Thor => {
            if visibility != envs::sim::Visibility::default() {
                anyhow::bail!(
                    "--visibility chooses the built-in simulator's rule; THOR has its own"
                );
            }
            let mut c = match config {
                Some(path) => python_bridge::thor::ThorConfig::load(path)?,
                None => python_bridge::thor::ThorConfig::default(),
            };
            if let Some(exe) = executable {
                c.executable = Some(exe.to_path_buf());
                c.check(Path::new("--thor-executable"))?;
            }
            Ok(agent::backend::Backend::Thor(c))
        }
        #[cfg(not(feature = "thor"))]
        EnvKind::Thor => {
            let _ = (config, executable, visibility);
            anyhow::bail!(
                "--env thor: this scene-llm was built without AI2-THOR support; rebuild with \
                 `cargo build --release -p agent --features thor` (needs Python 3 and ai2thor)"
            )
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LoopPlanner {
    /// The Scene-LLM checkpoint (default: the bundled one).
    SceneLlm,
    /// The ground-truth plan: the controller's upper bound.
    Oracle,
}

pub struct EvalArgs {
    pub data: PathBuf,
    pub selection: agent::eval::Selection,
    pub planner: LoopPlanner,
    pub checkpoint: Option<PathBuf>,
    pub workers: usize,
    pub results: PathBuf,
    pub resume: bool,
    pub keep_errors: bool,
    pub json: Option<PathBuf>,
    pub logs: Option<PathBuf>,
    pub options: LoopOptions,
    pub backend: agent::backend::Backend,
}

/// `i/n` → (i, n) with i < n.
pub fn parse_shard(text: &str) -> Result<(usize, usize), String> {
    let (i, n) = text
        .split_once('/')
        .ok_or_else(|| format!("--shard wants i/n, got {text:?}"))?;
    let (i, n): (usize, usize) = (
        i.parse()
            .map_err(|_| format!("--shard: {i:?} is not a number"))?,
        n.parse()
            .map_err(|_| format!("--shard: {n:?} is not a number"))?,
    );
    if n == 0 || i >= n {
        return Err(format!("--shard {text}: need 0 ≤ i < n"));
    }
    Ok((i, n))
}

fn report(
    results: &[agent::episode::EpisodeResult],
    header: &agent::eval::Header,
    json: Option<&Path>,
) -> Result<()> {
    report_with(results, header, json, Vec::new())
}

/// [`report`], with a merge's problems in the summary.
fn report_with(
    results: &[agent::episode::EpisodeResult],
    header: &agent::eval::Header,
    json: Option<&Path>,
    merge_problems: Vec<String>,
) -> Result<()> {
    let mut summary = Summary::of(results);
    summary.merge_problems = merge_problems;
    summary.command = "eval".into();
    // Format-1 headers name the checkpoint in the planner's name: `scene-llm (…)`.
    let (planner, old_checkpoint) = match header.planner.split_once(" (") {
        Some((p, rest)) => (p, Some(rest.trim_end_matches(')').to_string())),
        None => (header.planner.as_str(), None),
    };
    summary.planner = planner.into();
    summary.checkpoint = header.checkpoint.clone().or(old_checkpoint);
    summary.print();
    if let Some(path) = json {
        agent::files::write_atomic(
            path,
            (serde_json::to_string_pretty(&summary)? + "\n").as_bytes(),
        )?;
    }
    Ok(())
}

/// The checkpoint a model planner loads (default: the bundled one), and the model if the
/// planner is Scene-LLM.
pub fn load_model(
    statics: &StaticData,
    planner: LoopPlanner,
    checkpoint: Option<&Path>,
) -> Result<(Option<ModelPlanner>, PathBuf)> {
    match planner {
        LoopPlanner::SceneLlm => {
            let checkpoint = data::checkpoint_or_bundled(checkpoint)?;
            Ok((
                Some(ModelPlanner::load(&checkpoint, &statics.constants)?),
                checkpoint,
            ))
        }
        LoopPlanner::Oracle => {
            anyhow::ensure!(
                checkpoint.is_none(),
                "--checkpoint does not apply to --planner oracle (it follows the ground-truth plan)"
            );
            Ok((None, PathBuf::new()))
        }
    }
}

pub fn eval(statics: &StaticData, args: &EvalArgs) -> Result<()> {
    // Every output is checked, and the episodes chosen, before the model loads.
    if let Some(json) = &args.json {
        agent::files::check_output_file(json, "--json")?;
    }
    if args.results.is_dir() {
        anyhow::bail!(
            "--results {}: is a folder; give a file name",
            args.results.display()
        );
    }
    if let Some(logs) = &args.logs {
        agent::files::check_output_dir(logs, "--logs")?;
    }
    let episodes = agent::eval::selected_episodes(&args.data, &args.selection)?;
    if episodes.is_empty() {
        anyhow::bail!(
            "no episodes to evaluate: {}{} selects none",
            args.data.display(),
            args.selection.flags()
        );
    }
    let (mut model, checkpoint) = load_model(statics, args.planner, args.checkpoint.as_deref())?;
    if let Some(m) = &mut model {
        m.set_keep_to_goal(args.options.goal_constraint);
    }
    let (planner, planner_name) = match &model {
        Some(m) => (Planner::SceneLlm(m), "scene-llm".to_string()),
        None => (Planner::Oracle, "oracle".to_string()),
    };
    let bar = ProgressBar::new(episodes.len() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} episodes (eta {eta}) {msg}",
        )?
        .progress_chars("=> "),
    );
    let successes = std::sync::atomic::AtomicUsize::new(0);
    let on_episode = |r: &agent::episode::EpisodeResult| {
        let s = successes.fetch_add(usize::from(r.success), std::sync::atomic::Ordering::Relaxed)
            + usize::from(r.success);
        bar.inc(1);
        bar.set_message(format!("{s} succeeded"));
    };
    let run = EvalRun {
        data: &args.data,
        layouts: statics.layouts.clone(),
        constants: statics.constants.clone(),
        planner,
        planner_name,
        checkpoint: model.as_ref().map(|_| checkpoint.as_path()),
        selection: args.selection,
        options: args.options,
        backend: args.backend.clone(),
        episodes,
        workers: args.workers,
        results: &args.results,
        resume: args.resume,
        keep_errors: args.keep_errors,
        logs: args.logs.as_deref(),
        on_episode: &on_episode,
    };
    agent::interrupt::install()?;
    let (results, resumed, header) = match evaluate(&run) {
        Ok(r) => r,
        Err(e) => {
            bar.finish_and_clear();
            return Err(e);
        }
    };
    bar.set_position(results.len() as u64);
    bar.finish_and_clear();
    if resumed > 0 {
        println!(
            "resumed: {resumed} episodes were already in {}",
            args.results.display()
        );
    }
    report(&results, &header, args.json.as_deref())
}

pub fn merge_cmd(inputs: &[PathBuf], out: &Path, json: Option<&Path>, force: bool) -> Result<()> {
    agent::files::check_output_file(out, "--out")?;
    if let Some(json) = json {
        agent::files::check_output_file(json, "--json")?;
    }
    let refs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
    let merged = merge(&refs, out, force)?;
    for p in &merged.problems {
        eprintln!("warning: {p}");
    }
    if let Some(why) = &merged.unchecked {
        eprintln!("note: not checked for missing episodes: {why}");
    }
    println!(
        "merged {} episodes into {}",
        merged.episodes.len(),
        out.display()
    );
    report_with(&merged.episodes, &merged.header, json, merged.problems)
}
