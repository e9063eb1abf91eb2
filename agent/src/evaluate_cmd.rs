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
) -> Result<agent::backend::Backend> {
    match kind {
        EnvKind::Builtin => {
            if config.is_some() || executable.is_some() {
                anyhow::bail!("--thor-config and --thor-executable need --env thor");
            }
            Ok(agent::backend::Backend::Builtin)
        }
        #[cfg(feature = "thor")]
        EnvKind::Thor => {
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
            let _ = (config, executable);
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
    pub episodes: Option<usize>,
    pub planner: LoopPlanner,
    pub checkpoint: Option<PathBuf>,
    pub workers: usize,
    pub shard: Option<(usize, usize)>,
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

fn report(results: &[agent::episode::EpisodeResult], json: Option<&Path>) -> Result<()> {
    let summary = Summary::of(results);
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
fn load_model(
    statics: &StaticData,
    planner: LoopPlanner,
    checkpoint: Option<&Path>,
) -> Result<(Option<ModelPlanner>, PathBuf)> {
    let checkpoint = checkpoint.map_or_else(data::default_checkpoint, Path::to_path_buf);
    let model = match planner {
        LoopPlanner::SceneLlm => Some(ModelPlanner::load(&checkpoint, &statics.constants)?),
        LoopPlanner::Oracle => None,
    };
    Ok((model, checkpoint))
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
    let episodes = agent::eval::selected_episodes(&args.data, args.episodes, args.shard)?;
    if episodes.is_empty() {
        let mut chosen = Vec::new();
        if let Some(n) = args.episodes {
            chosen.push(format!("--episodes {n}"));
        }
        if let Some((i, k)) = args.shard {
            chosen.push(format!("--shard {i}/{k}"));
        }
        anyhow::bail!(
            "no episodes to evaluate: {}{} selects none",
            args.data.display(),
            if chosen.is_empty() {
                String::new()
            } else {
                format!(" with {}", chosen.join(" "))
            }
        );
    }
    let (model, checkpoint) = load_model(statics, args.planner, args.checkpoint.as_deref())?;
    let (planner, planner_name) = match &model {
        Some(m) => (
            Planner::SceneLlm(m),
            format!("scene-llm ({})", checkpoint.display()),
        ),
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
    agent::files::check_output_file(out, "--out")?;
    if let Some(json) = json {
        agent::files::check_output_file(json, "--json")?;
    }
    let refs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
    let all = merge(&refs, out)?;
    println!("merged {} episodes into {}", all.len(), out.display());
    report(&all, json)
}

pub struct DemoArgs {
    pub data: PathBuf,
    pub task: String,
    pub repeat_idx: usize,
    pub goal: Option<String>,
    pub planner: LoopPlanner,
    pub checkpoint: Option<PathBuf>,
}

/// A step-by-step planning demo of one episode on the terminal.
pub fn demo(statics: &StaticData, args: &DemoArgs) -> Result<()> {
    if let Some(g) = &args.goal {
        anyhow::ensure!(
            !g.trim().is_empty(),
            "--goal is empty: give an instruction, or leave --goal out to use the annotation's"
        );
    }
    let trajectory = std::sync::Arc::new(data::find_trajectory(&args.data, &args.task)?);
    anyhow::ensure!(
        args.repeat_idx < trajectory.turk_annotations.anns.len().max(1),
        "--repeat {} but {} has {} annotations",
        args.repeat_idx,
        trajectory.task,
        trajectory.turk_annotations.anns.len()
    );
    let episode = envs::alfred::Episode {
        trajectory,
        repeat_idx: args.repeat_idx,
    };
    let (model, _) = load_model(statics, args.planner, args.checkpoint.as_deref())?;
    let planner = model.as_ref().map_or(Planner::Oracle, Planner::SceneLlm);
    let goal = args
        .goal
        .clone()
        .unwrap_or_else(|| episode.goal_instruction().to_string());
    println!("task: {}\ngoal: {goal}", episode.trajectory.task);
    if args.goal.is_some() {
        // The simulator can only check the goal conditions of the trajectory's own task.
        println!(
            "note: success is judged on this trajectory's task, {} (\"{}\"), not on the typed goal",
            episode.trajectory.task_type.as_deref().unwrap_or("?"),
            episode.goal_instruction()
        );
    }
    println!();
    let mut n = 0;
    let hooks = agent::episode::Hooks {
        goal: Some(goal),
        on_step: Some(Box::new(
            |r: &agent::episode::HighLevelRecord, p: envs::alfred::GoalProgress| {
                n += 1;
                if !r.saw.is_empty() {
                    println!("{n:>2}. I saw {}", r.saw);
                }
                println!("    Next-step: {}", r.step);
                let actions: Vec<String> = r
                    .actions
                    .iter()
                    .map(|a| match &a.failure {
                        None => a.action.to_string(),
                        Some(f) => format!("{} (failed: {f})", a.action),
                    })
                    .collect();
                println!(
                    "    actions: {}",
                    if actions.is_empty() {
                        "none".into()
                    } else {
                        actions.join(", ")
                    }
                );
                match &r.failure {
                    None => println!("    done; goal conditions {}/{}", p.met, p.total),
                    Some(f) => println!("    FAILED: {f}; goal conditions {}/{}", p.met, p.total),
                }
            },
        )),
    };
    let mut sim = envs::Simulator::new(statics.layouts.clone(), statics.constants.clone());
    let (result, _) = agent::episode::run_episode_with(
        &mut sim,
        &episode,
        &statics.constants,
        &planner,
        &LoopOptions::default(),
        hooks,
    )?;
    println!(
        "\n{}: {}/{} goal conditions, {} steps, {} failed actions ({})",
        if result.success { "SUCCESS" } else { "FAILURE" },
        result.goal_conditions_met,
        result.goal_conditions_total,
        result.path_len_agent,
        result.fails,
        result.ended_because
    );
    Ok(())
}
