//! `scene-llm demo`: one episode step by step on the terminal.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use agent::data::{self, StaticData};
use agent::episode::{LoopOptions, Planner};

use super::eval::{load_model, PlannerArg};

/// `scene-llm demo`.
#[derive(clap::Args)]
pub struct DemoArgs {
    /// Trajectories to search (default: the bundled valid_seen).
    #[arg(long)]
    data: Option<PathBuf>,
    /// The trajectory: its task name or a unique part of it.
    #[arg(long)]
    task: String,
    /// Which annotation's instruction.
    #[arg(long = "repeat", value_name = "REPEAT", default_value_t = 0)]
    repeat_idx: usize,
    /// Your own instruction instead of the annotation's.
    #[arg(long)]
    goal: Option<String>,
    /// Who plans the high-level steps.
    #[arg(long, value_enum, default_value = "scene-llm")]
    planner: PlannerArg,
    /// Checkpoint folder (default: the bundled data/model).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Also write the episode's viewer here (`scene-llm view`; its log is DIR/log.jsonl).
    #[arg(long, value_name = "DIR")]
    view: Option<PathBuf>,
}

impl DemoArgs {
    pub fn run(self, data_dir: Option<&Path>) -> Result<()> {
        let (statics, data) = super::statics_and_episodes(data_dir, self.data.clone())?;
        demo(&statics, &data, &self)
    }
}

/// A step-by-step planning demo of one episode on the terminal.
fn demo(statics: &StaticData, data: &Path, args: &DemoArgs) -> Result<()> {
    if let Some(g) = &args.goal {
        anyhow::ensure!(
            !g.trim().is_empty(),
            "--goal is empty: give an instruction, or leave --goal out to use the annotation's"
        );
    }
    let trajectory = std::sync::Arc::new(data::find_trajectory(data, &args.task)?);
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
    if let Some(dir) = &args.view {
        agent::files::check_output_dir(dir, "--view")?;
    }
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
        on_step: Some(Box::new(|v: &agent::episode::StepView<'_>| {
            n += 1;
            print_step(n, v.record, v.progress);
        })),
        ..Default::default()
    };
    let mut sim = envs::Simulator::new(statics.layouts.clone(), statics.constants.clone());
    let (result, records) = agent::episode::run_episode_with(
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
    if let Some(dir) = &args.view {
        write_view(
            statics,
            data,
            dir,
            args.planner,
            &episode,
            &records,
            &result,
        )?;
    }
    Ok(())
}

/// One high-level step on the terminal: what the model saw, the step, its actions and the
/// goal conditions met so far.
fn print_step(n: usize, r: &agent::episode::HighLevelRecord, p: envs::alfred::GoalProgress) {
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
}

/// `--view DIR`: the episode's log (DIR/log.jsonl) and its viewer; the viewer re-executes the
/// log, and the demo's is kept beside it.
fn write_view(
    statics: &StaticData,
    data: &Path,
    dir: &Path,
    kind: PlannerArg,
    episode: &envs::alfred::Episode,
    records: &[agent::episode::HighLevelRecord],
    result: &agent::episode::EpisodeResult,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let log = dir.join("log.jsonl");
    let data =
        std::fs::canonicalize(data).with_context(|| format!("reading {}", data.display()))?;
    let name = match kind {
        PlannerArg::SceneLlm => "scene-llm",
        PlannerArg::Oracle => "oracle",
    };
    agent::episode_log::write_log(&log, &data, name, records, result)?;
    let view = agent::viewer::write_single(
        dir,
        statics.layouts.clone(),
        statics.constants.clone(),
        &format!("demo of {}", episode.trajectory.task),
    )?;
    println!(
        "viewer: {}#episode={}",
        dir.join("index.html").display(),
        view.id
    );
    Ok(())
}
