//! `scene-llm eval` and `scene-llm merge`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};

use agent::data::{self, StaticData};
use agent::episode::{LoopOptions, Planner};
use agent::eval::{evaluate, merge, EvalRun, Summary};
use agent::planning::ModelPlanner;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LoopPlanner {
    /// The Scene-LLM checkpoint (default: the bundled one).
    SceneLlm,
    /// The ground-truth plan: the controller's upper bound.
    Oracle,
}

pub struct EvalArgs {
    pub data: PathBuf,
    pub episodes: Option<usize>,
    pub planner: LoopPlanner,
    pub checkpoint: Option<PathBuf>,
    pub workers: usize,
    pub shard: Option<(usize, usize)>,
    pub results: PathBuf,
    pub resume: bool,
    pub json: Option<PathBuf>,
    pub options: LoopOptions,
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

fn report(results: &[agent::episode::EpisodeResult], json: Option<&Path>) -> Result<()> {
    let summary = Summary::of(results);
    summary.print();
    if let Some(path) = json {
        std::fs::write(path, serde_json::to_string_pretty(&summary)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

pub fn eval(statics: &StaticData, args: &EvalArgs) -> Result<()> {
    let checkpoint = args
        .checkpoint
        .clone()
        .unwrap_or_else(data::default_checkpoint);
    let model = match args.planner {
        LoopPlanner::SceneLlm => Some(ModelPlanner::load(&checkpoint, &statics.constants)?),
        LoopPlanner::Oracle => None,
    };
    let (planner, planner_name) = match &model {
        Some(m) => (
            Planner::SceneLlm(m),
            format!("scene-llm ({})", checkpoint.display()),
        ),
        None => (Planner::Oracle, "oracle".to_string()),
    };
    let total = agent::eval::selected_episodes(&args.data, args.episodes, args.shard)?.len();
    let bar = ProgressBar::new(total as u64);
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
        bar.set_message(format!("{s} succeeded"));
        bar.inc(1);
    };
    let run = EvalRun {
        data: &args.data,
        layouts: statics.layouts.clone(),
        constants: statics.constants.clone(),
        planner,
        planner_name,
        options: args.options,
        limit: args.episodes,
        shard: args.shard,
        workers: args.workers,
        results: &args.results,
        resume: args.resume,
        on_episode: &on_episode,
    };
    let (results, resumed) = evaluate(&run)?;
    bar.set_position(results.len() as u64);
    bar.finish_and_clear();
    if resumed > 0 {
        println!(
            "resumed: {resumed} episodes were already in {}",
            args.results.display()
        );
    }
    report(&results, args.json.as_deref())
}

pub fn merge_cmd(inputs: &[PathBuf], out: &Path, json: Option<&Path>) -> Result<()> {
    let refs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
    let all = merge(&refs, out)?;
    println!("merged {} episodes into {}", all.len(), out.display());
    report(&all, json)
}
