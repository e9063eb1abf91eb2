//! `scene-llm eval` and `scene-llm merge`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};

use agent::data::{self, StaticData};
use agent::episode::{LoopOptions, Planner};
use agent::eval::{evaluate, merge, EvalRun, Summary};
use agent::planning::SceneLlm;

use super::{ChooseArgs, VisibilityArg};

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

/// `--planner` of `eval` and `demo`: who plans the high-level steps.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PlannerArg {
    /// The Scene-LLM checkpoint (default: the bundled one).
    SceneLlm,
    /// The ground-truth plan: the controller's upper bound.
    Oracle,
}

/// `scene-llm eval`.
#[derive(clap::Args)]
pub struct EvalArgs {
    /// Episodes (default: the bundled valid_seen).
    #[arg(long)]
    data: Option<PathBuf>,
    #[command(flatten)]
    choose: ChooseArgs,
    /// Who plans the high-level steps.
    #[arg(long, value_enum, default_value = "scene-llm")]
    planner: PlannerArg,
    /// Checkpoint folder (default: the bundled data/model).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Keep decoding to the goal parser of this checkpoint (e.g. the bundled data/model), for a
    /// checkpoint trained without one; its prompts are unchanged (recorded in the results).
    #[arg(long)]
    goal_parser_from: Option<PathBuf>,
    /// Episodes run at once, each with its own simulator.
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// Results file (JSON lines; a header, then one line per episode). Default:
    /// runs/eval/<planner>[-no-ego][-no-scene][-thor][-sample-N-seed-S][-shard-i-n].jsonl.
    #[arg(long)]
    results: Option<PathBuf>,
    /// Continue a results file written by the same run.
    #[arg(long)]
    resume: bool,
    /// With --resume: keep the episodes that ended in an error of the run (a scene that
    /// could not be built, a simulator that died) instead of running them again.
    #[arg(long, requires = "resume")]
    keep_errors: bool,
    /// Write the summary (SR, GC, PLW, HLP, parameters; by task type) as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write every episode's step log (JSON lines) into this folder.
    #[arg(long)]
    logs: Option<PathBuf>,
    /// Ablation: keep the start frame's "I saw" instead of re-describing every step.
    #[arg(long)]
    no_egocentric_update: bool,
    /// Ablation: keep the start look-around's scene tokens instead of the updated memory.
    #[arg(long)]
    no_scene_update: bool,
    /// Let the decoder choose any valid step, even one that leaves the goal parser's
    /// reading (another object, destination or appliance than the parse names).
    #[arg(long)]
    no_goal_constraint: bool,
    /// Keep the model's place before each pickup even where the frames have shown the
    /// object resting elsewhere.
    #[arg(long)]
    no_seen_places: bool,
    /// Where episodes run: the built-in simulator, or AI2-THOR through the ai2thor
    /// Python client (build with `--features thor`).
    #[arg(long, value_enum, default_value = "builtin")]
    env: EnvKind,
    /// AI2-THOR controller settings (JSON: executable, x_display, platform, width,
    /// height, quality, python_path, home, server_timeout_s); ALFRED's defaults otherwise.
    #[arg(long)]
    thor_config: Option<PathBuf>,
    /// The Unity build (or thor-standin) for `--env thor`.
    #[arg(long)]
    thor_executable: Option<PathBuf>,
    /// The built-in simulator's visibility rule (see `replay --visibility`); the results
    /// record it, so runs under different rules are never merged or resumed together.
    #[arg(long, default_value = "rays")]
    visibility: VisibilityArg,
}

impl EvalArgs {
    pub fn run(self, data_dir: Option<&Path>) -> Result<()> {
        // Each worker runs whole episodes: its model queries (small matrices, one token at a
        // time) go faster on its own thread than split across cores every other worker also
        // uses. candle reads this variable at each matmul; set here before any worker starts,
        // over the count `main` pinned. A user's value wins.
        if self.workers > 1 && !planner::model::thread_count_is_users() {
            std::env::set_var("RAYON_NUM_THREADS", "1");
        }
        let backend = backend(
            self.env,
            self.thor_config.as_deref(),
            self.thor_executable.as_deref(),
            self.visibility.rule(),
        )?;
        let (statics, data) = super::statics_and_episodes(data_dir, self.data.clone())?;
        let results = self
            .results
            .clone()
            .unwrap_or_else(|| self.default_results());
        let scene_llm = self.planner == PlannerArg::SceneLlm;
        let run = EvalCmd {
            data,
            selection: self.choose.selection(),
            planner: self.planner,
            checkpoint: self.checkpoint,
            goal_parser_from: self.goal_parser_from,
            workers: self.workers,
            results,
            resume: self.resume,
            keep_errors: self.keep_errors,
            json: self.json,
            logs: self.logs,
            options: LoopOptions {
                egocentric_update: !self.no_egocentric_update,
                scene_update: !self.no_scene_update,
                goal_constraint: !self.no_goal_constraint && scene_llm,
                seen_places: !self.no_seen_places && scene_llm,
                ..Default::default()
            },
            backend,
        };
        eval(&statics, &run)
    }

    /// runs/eval/<planner>[-no-ego][-no-scene][…].jsonl: a name per kind of run, so that
    /// runs of different kinds never resume each other's file.
    fn default_results(&self) -> PathBuf {
        let mut name = match self.planner {
            PlannerArg::SceneLlm => "scene-llm".to_string(),
            PlannerArg::Oracle => "oracle".to_string(),
        };
        for (on, suffix) in [
            (self.no_egocentric_update, "-no-ego"),
            (self.no_scene_update, "-no-scene"),
            (self.no_goal_constraint, "-no-goal-constraint"),
            (self.goal_parser_from.is_some(), "-borrowed-goal-parser"),
            (self.no_seen_places, "-no-seen-places"),
            (self.env == EnvKind::Thor, "-thor"),
        ] {
            if on {
                name.push_str(suffix);
            }
        }
        if let Some(n) = self.choose.sample {
            name.push_str(&format!("-sample-{n}-seed-{}", self.choose.seed));
        }
        if let Some((i, n)) = self.choose.shard {
            name.push_str(&format!("-shard-{i}-{n}"));
        }
        PathBuf::from("runs/eval").join(name + ".jsonl")
    }
}

/// What one `eval` runs, resolved from [`EvalArgs`].
struct EvalCmd {
    data: PathBuf,
    selection: agent::eval::Selection,
    planner: PlannerArg,
    checkpoint: Option<PathBuf>,
    goal_parser_from: Option<PathBuf>,
    workers: usize,
    results: PathBuf,
    resume: bool,
    keep_errors: bool,
    json: Option<PathBuf>,
    logs: Option<PathBuf>,
    options: LoopOptions,
    backend: agent::backend::Backend,
}

/// `scene-llm merge`.
#[derive(clap::Args)]
pub struct MergeArgs {
    /// Shard results files.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// The merged results file (may be one of the inputs: it is replaced whole).
    #[arg(long)]
    out: PathBuf,
    /// Write the merged summary as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Merge although shards are missing, short of episodes or overlap (each is named,
    /// and listed in the summary as merge_problems); without it such a merge is refused.
    #[arg(long)]
    force: bool,
}

impl MergeArgs {
    pub fn run(self) -> Result<()> {
        merge_cmd(&self.inputs, &self.out, self.json.as_deref(), self.force)
    }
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
    planner: PlannerArg,
    checkpoint: Option<&Path>,
) -> Result<(Option<SceneLlm>, PathBuf)> {
    match planner {
        PlannerArg::SceneLlm => {
            let checkpoint = data::checkpoint_or_bundled(checkpoint)?;
            Ok((
                Some(SceneLlm::load(&checkpoint, &statics.constants)?),
                checkpoint,
            ))
        }
        PlannerArg::Oracle => {
            anyhow::ensure!(
                checkpoint.is_none(),
                "--checkpoint does not apply to --planner oracle (it follows the ground-truth plan)"
            );
            Ok((None, PathBuf::new()))
        }
    }
}

fn eval(statics: &StaticData, args: &EvalCmd) -> Result<()> {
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
    anyhow::ensure!(
        args.goal_parser_from.is_none() || args.planner == PlannerArg::SceneLlm,
        "--goal-parser-from applies to --planner scene-llm only"
    );
    let reader = super::borrowed_goal_reader(args.goal_parser_from.as_deref())?;
    let (mut model, checkpoint) = load_model(statics, args.planner, args.checkpoint.as_deref())?;
    if let Some(m) = &mut model {
        if let Some(r) = reader {
            m.borrow_goal_reader(r)
                .with_context(|| format!("--goal-parser-from with {}", checkpoint.display()))?;
        }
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
        goal_parser_from: args.goal_parser_from.as_deref(),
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

fn merge_cmd(inputs: &[PathBuf], out: &Path, json: Option<&Path>, force: bool) -> Result<()> {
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
