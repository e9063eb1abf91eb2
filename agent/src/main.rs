//! The `scene-llm` command line.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use agent::data::{self, StaticData};
use agent::pictures;
use agent::replay;
use envs::alfred::expert_actions;
use envs::{Env, Simulator};

mod evaluate_cmd;
mod learning;

#[derive(Parser)]
#[command(
    name = "scene-llm",
    version,
    about = "Scene-LLM embodied planning on ALFRED"
)]
struct Cli {
    /// Folder with layouts.json.gz and constants.json (default: the bundled data/alfred).
    #[arg(long, global = true)]
    data_dir: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Replay the expert's low-level actions of every trajectory in the built-in simulator and
    /// check ALFRED's goal conditions at the end.
    Replay {
        /// A .jsonl.gz / .jsonl file, a traj_data.json, or a json_2.1.0 directory tree
        /// (default: the bundled valid_seen).
        #[arg(long)]
        data: Option<PathBuf>,
        /// Replay only the first N trajectories.
        #[arg(long)]
        limit: Option<usize>,
        /// Write the report as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// How interaction targets count as visible: `rendered` (occlusion-aware frames) or
        /// `geometric` (view frustum and reach only; no rendering).
        #[arg(long, default_value = "rendered")]
        visibility: VisibilityArg,
        /// Instead of the expert: re-execute an episode log written by `eval --logs` and check
        /// that it reaches the same outcome.
        #[arg(long)]
        log: Option<PathBuf>,
        /// With --log: write every frame and a top-down map of the path here.
        #[arg(long)]
        frames: Option<PathBuf>,
    },
    /// Train the `tiny` backbone: stage 1 (projection only) on frame–language pairs, stage 2
    /// (everything) on planning and frame pairs from expert data; resumes when OUT already holds
    /// a checkpoint.
    Train {
        /// Training trajectories (e.g. ../shared/alfred/train.jsonl.gz).
        #[arg(long)]
        data: PathBuf,
        /// Checkpoint folder: weights, optimiser, tokenizer, pairs.jsonl, loss.csv, loss.png.
        #[arg(long)]
        out: PathBuf,
        /// 1: the projection only, on frame–language pairs; 2: everything, on plans and pairs.
        #[arg(long, default_value_t = 2)]
        stage: u8,
        /// Length of the schedule (warm-up 5%, cosine decay); a resumed run goes on to it.
        #[arg(long, default_value_t = 2000)]
        steps: usize,
        /// Examples per step.
        #[arg(long, default_value_t = 8)]
        batch: usize,
        /// Peak learning rate (AdamW); a resumed run keeps the one it started with.
        #[arg(long, default_value_t = 1e-3)]
        lr: f64,
        /// Seed of the initial weights and of the batches drawn at each step.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Use only the first N trajectories.
        #[arg(long)]
        limit: Option<usize>,
        /// Save a checkpoint every N steps (at least 1).
        #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(1..))]
        checkpoint_every: u64,
        /// Start from this checkpoint's weights (stage 2 after stage 1).
        #[arg(long)]
        init: Option<PathBuf>,
        /// Stop at this step, short of the schedule's --steps (resume later to go on).
        #[arg(long)]
        until: Option<usize>,
        /// How the 3D tokens are made (recorded in the checkpoint).
        #[arg(long, value_enum, default_value = "paper")]
        tokens: TokensArg,
        /// Read the goal as goal tokens: the frozen MiniLM encoder's state of every WordPiece
        /// token (data/encoder), projected like the 3D tokens, instead of the decoder's words.
        #[arg(long)]
        goal_tokens: bool,
        /// The "I saw" texts to train on (recorded in the checkpoint): grounded names each
        /// object's support and state.
        #[arg(long, value_enum, default_value = "grounded")]
        saw: SawArg,
        /// Add up to N of the loop's own queries per train trajectory (the expert replayed,
        /// the memory and frame at each step's start, a Navigation asked again mid-walk) and
        /// give them 30% of the planning slots of a batch.
        #[arg(long, default_value_t = 0)]
        loop_steps: usize,
        /// Fit the goal parser (small heads over the goal tokens' states naming the task type,
        /// object, destination and movable receptacle) and write its sentence into every
        /// planning prompt (` Goal: put a hot apple in the fridge.`); needs --goal-tokens.
        #[arg(long, requires = "goal_tokens")]
        goal_parse: bool,
    },
    /// Static high-level planning: each episode's whole plan from the initial state, scored by
    /// exact match (HLP) against the ground truth.
    Plan {
        /// Episodes (default: the bundled valid_seen).
        #[arg(long)]
        data: Option<PathBuf>,
        /// Who plans.
        #[arg(long, value_enum, default_value = "scene-llm")]
        planner: learning::PlannerKind,
        /// A checkpoint folder written by `scene-llm train` (default: the bundled data/model).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// Only the first N trajectories (each with all its annotations).
        #[arg(long)]
        limit: Option<usize>,
        /// Write the scores as JSON here (overall and by task type).
        #[arg(long)]
        json: Option<PathBuf>,
        /// Print every predicted plan beside the expected one.
        #[arg(long)]
        verbose: bool,
        /// Reworded goals (JSON lines of task, repeat_idx, paraphrase, e.g.
        /// data/paraphrases/valid_seen.jsonl): plan only their episodes, under the reworded and
        /// the original words, and report both.
        #[arg(long)]
        goals: Option<PathBuf>,
        /// Beams of the model's search for the most probable plan (1: greedy).
        #[arg(long, default_value_t = 1)]
        beam: usize,
        /// Plan from the simulator's "I saw" of the start frame (an upper bound) instead of
        /// the model's own, which the agent loop reads.
        #[arg(long)]
        true_description: bool,
    },
    /// Score the model's own "I saw" against the simulator's on the start frame and one other
    /// look-around frame of each trajectory: object precision and recall, support accuracy.
    Describe {
        /// Trajectories (default: the bundled valid_seen).
        #[arg(long)]
        data: Option<PathBuf>,
        /// A checkpoint folder (default: the bundled data/model).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// Only the first N trajectories.
        #[arg(long)]
        limit: Option<usize>,
        /// Write the scores as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Print every frame's two texts.
        #[arg(long)]
        verbose: bool,
    },
    /// Run ALFRED episodes with the agent loop (Scene-LLM or the oracle plan) and the
    /// low-level controller; every finished episode is appended to the results file at once.
    Eval {
        /// Episodes (default: the bundled valid_seen).
        #[arg(long)]
        data: Option<PathBuf>,
        /// Only the first N episodes.
        #[arg(long)]
        episodes: Option<usize>,
        /// Who plans the high-level steps.
        #[arg(long, value_enum, default_value = "scene-llm")]
        planner: evaluate_cmd::LoopPlanner,
        /// Checkpoint folder (default: the bundled data/model).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// Episodes run at once, each with its own simulator.
        #[arg(long, default_value_t = 2)]
        workers: usize,
        /// Run only episodes i, i + n, i + 2n, … (`i/n`).
        #[arg(long, value_parser = evaluate_cmd::parse_shard)]
        shard: Option<(usize, usize)>,
        /// Results file (JSON lines; a header, then one line per episode). Default:
        /// runs/eval/<planner>[-no-ego][-no-scene][-shard-i-n].jsonl.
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
        /// Where episodes run: the built-in simulator, or AI2-THOR through the ai2thor
        /// Python client (build with `--features thor`).
        #[arg(long, value_enum, default_value = "builtin")]
        env: evaluate_cmd::EnvKind,
        /// AI2-THOR controller settings (JSON: executable, x_display, platform, width,
        /// height, quality, python_path, home, server_timeout_s); ALFRED's defaults otherwise.
        #[arg(long)]
        thor_config: Option<PathBuf>,
        /// The Unity build (or thor-standin) for `--env thor`.
        #[arg(long)]
        thor_executable: Option<PathBuf>,
    },
    /// A step-by-step planning demo of one episode: "I saw", the next step, its low-level
    /// actions and the goal conditions met so far.
    Demo {
        /// Trajectories to search (default: the bundled valid_seen).
        #[arg(long)]
        data: Option<PathBuf>,
        /// The trajectory: its task name or a unique part of it.
        #[arg(long)]
        task: String,
        /// Which annotation's instruction.
        #[arg(long, default_value_t = 0)]
        repeat: usize,
        /// Your own instruction instead of the annotation's.
        #[arg(long)]
        goal: Option<String>,
        /// Who plans the high-level steps.
        #[arg(long, value_enum, default_value = "scene-llm")]
        planner: evaluate_cmd::LoopPlanner,
        /// Checkpoint folder (default: the bundled data/model).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
    },
    /// Merge the results files of shards of one evaluation and print the summary.
    Merge {
        /// Shard results files.
        #[arg(required = true)]
        inputs: Vec<PathBuf>,
        /// The merged results file (may be one of the inputs: it is replaced whole).
        #[arg(long)]
        out: PathBuf,
        /// Write the merged summary as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Write PNGs (RGB, depth, instance segmentation) of what the agent sees at a step of a
    /// trajectory's expert replay.
    Render {
        /// Trajectories to search (default: the bundled valid_seen).
        #[arg(long)]
        data: Option<PathBuf>,
        /// The trajectory: its task name or a unique part of it.
        #[arg(long)]
        task: String,
        /// Render after this many expert actions (default 0: the start).
        #[arg(long, default_value_t = 0)]
        step: usize,
        /// Instead of one step, render the frame before every expert interaction.
        #[arg(long)]
        interactions: bool,
        /// Voxel size of the top-down scene picture, metres.
        #[arg(long, default_value_t = planner::voxels::DEFAULT_RESOLUTION_M)]
        voxel: f32,
        /// Folder for the PNGs.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum VisibilityArg {
    Rendered,
    Geometric,
}

/// The 3D-token recipes `train` offers.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum TokensArg {
    /// The paper's 0.18 m grid; every class once and what it rests on, then by points.
    Paper,
    /// A 0.5 m grid, the voxels with most points (the earlier bundled checkpoints).
    Coarse,
}

/// The "I saw" formats `train` offers.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum SawArg {
    /// Class, direction, distance (the earlier bundled checkpoints).
    Plain,
    /// Also what each object rests on or is inside, and its state.
    Grounded,
}

/// A closed pipe (`scene-llm demo | head`) ends the program quietly with the status a shell
/// reports for SIGPIPE, instead of a panic: `println!` panics on EPIPE, and Rust ignores SIGPIPE.
fn quiet_on_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let message = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if message.starts_with("failed printing to std") && message.contains("Broken pipe") {
            std::process::exit(141);
        }
        default(info);
    }));
}

fn main() -> Result<()> {
    quiet_on_broken_pipe();
    let cli = Cli::parse();
    let data_dir = cli.data_dir.unwrap_or_else(data::default_dir);
    match cli.command {
        Command::Train {
            data,
            out,
            stage,
            steps,
            batch,
            lr,
            seed,
            limit,
            checkpoint_every,
            init,
            until,
            tokens,
            goal_tokens,
            saw,
            loop_steps,
            goal_parse,
        } => {
            let statics = StaticData::load(&data_dir)?;
            let args = learning::TrainArgs {
                data,
                out,
                stage,
                steps,
                batch,
                learning_rate: lr,
                seed,
                limit,
                checkpoint_every: usize::try_from(checkpoint_every)?,
                init,
                until,
                tokens: match tokens {
                    TokensArg::Paper => planner::tokens::TokenRecipe::PAPER,
                    TokensArg::Coarse => planner::tokens::TokenRecipe::COARSE,
                },
                goal_tokens,
                saw: match saw {
                    SawArg::Plain => planner::saw::SawFormat::Plain,
                    SawArg::Grounded => planner::saw::SawFormat::Grounded,
                },
                loop_steps,
                goal_parse,
            };
            learning::train(&statics, &args)?;
        }
        Command::Plan {
            data,
            planner,
            checkpoint,
            limit,
            json,
            verbose,
            goals,
            beam,
            true_description,
        } => {
            let statics = StaticData::load(&data_dir)?;
            let data = data.unwrap_or_else(data::default_trajectories);
            anyhow::ensure!(beam >= 1, "--beam must be at least 1");
            learning::plan(
                &statics,
                &data,
                &learning::PlanOptions {
                    kind: planner,
                    checkpoint: checkpoint.as_deref(),
                    limit,
                    json: json.as_deref(),
                    verbose,
                    goals: goals.as_deref(),
                    beam,
                    true_description,
                },
            )?;
        }
        Command::Describe {
            data,
            checkpoint,
            limit,
            json,
            verbose,
        } => {
            let statics = StaticData::load(&data_dir)?;
            let data = data.unwrap_or_else(data::default_trajectories);
            learning::describe_scores(
                &statics,
                &data,
                checkpoint.as_deref(),
                limit,
                json.as_deref(),
                verbose,
            )?;
        }
        Command::Eval {
            data,
            episodes,
            planner,
            checkpoint,
            workers,
            shard,
            results,
            resume,
            keep_errors,
            json,
            no_egocentric_update,
            no_scene_update,
            logs,
            env,
            thor_config,
            thor_executable,
        } => {
            // Each worker runs whole episodes: its model queries (small matrices, one token at a
            // time) go faster on its own thread than split across cores every other worker also
            // uses — 1.5× on the bundled valid_seen with 2 workers on 2 cores. candle reads this
            // variable at each matmul; set here before any worker starts. A user's value wins.
            if workers > 1 && std::env::var_os("RAYON_NUM_THREADS").is_none() {
                std::env::set_var("RAYON_NUM_THREADS", "1");
            }
            let backend =
                evaluate_cmd::backend(env, thor_config.as_deref(), thor_executable.as_deref())?;
            let statics = StaticData::load(&data_dir)?;
            let results = results.unwrap_or_else(|| {
                let mut name = match planner {
                    evaluate_cmd::LoopPlanner::SceneLlm => "scene-llm".to_string(),
                    evaluate_cmd::LoopPlanner::Oracle => "oracle".to_string(),
                };
                if no_egocentric_update {
                    name.push_str("-no-ego");
                }
                if no_scene_update {
                    name.push_str("-no-scene");
                }
                if env == evaluate_cmd::EnvKind::Thor {
                    name.push_str("-thor");
                }
                if let Some((i, n)) = shard {
                    name.push_str(&format!("-shard-{i}-{n}"));
                }
                PathBuf::from("runs/eval").join(name + ".jsonl")
            });
            let args = evaluate_cmd::EvalArgs {
                data: data.unwrap_or_else(data::default_trajectories),
                episodes,
                planner,
                checkpoint,
                workers,
                shard,
                results,
                resume,
                keep_errors,
                json,
                logs,
                options: agent::episode::LoopOptions {
                    egocentric_update: !no_egocentric_update,
                    scene_update: !no_scene_update,
                    ..Default::default()
                },
                backend,
            };
            evaluate_cmd::eval(&statics, &args)?;
        }
        Command::Demo {
            data,
            task,
            repeat,
            goal,
            planner,
            checkpoint,
        } => {
            let statics = StaticData::load(&data_dir)?;
            evaluate_cmd::demo(
                &statics,
                &evaluate_cmd::DemoArgs {
                    data: data.unwrap_or_else(data::default_trajectories),
                    task,
                    repeat_idx: repeat,
                    goal,
                    planner,
                    checkpoint,
                },
            )?;
        }
        Command::Merge { inputs, out, json } => {
            evaluate_cmd::merge_cmd(&inputs, &out, json.as_deref())?;
        }
        Command::Render {
            data,
            task,
            step,
            interactions,
            voxel,
            out,
        } => render(&data_dir, data, &task, step, interactions, voxel, &out)?,
        Command::Replay {
            data,
            limit,
            json,
            visibility,
            log,
            frames,
        } => {
            if let Some(out) = &json {
                agent::files::check_output_file(out, "--json")?;
            }
            if let Some(log) = log {
                let statics = StaticData::load(&data_dir)?;
                let r = agent::episode_log::replay_log(
                    &log,
                    statics.layouts,
                    statics.constants,
                    frames.as_deref(),
                )?;
                for m in &r.mismatches {
                    eprintln!("MISMATCH {m}");
                }
                println!(
                    "{}: {} steps re-executed; goal conditions {}/{} (log: {}/{}); {}",
                    r.task,
                    r.steps,
                    r.progress.met,
                    r.progress.total,
                    r.logged.met,
                    r.logged.total,
                    if r.same_outcome() {
                        "same outcome"
                    } else {
                        "DIFFERENT outcome"
                    }
                );
                if let Some(out) = json {
                    agent::files::write_atomic(
                        &out,
                        (serde_json::to_string_pretty(&r)? + "\n").as_bytes(),
                    )?;
                }
                anyhow::ensure!(r.same_outcome(), "{} did not reproduce", log.display());
                return Ok(());
            }
            let path = data.unwrap_or_else(data::default_trajectories);
            let statics = StaticData::load(&data_dir).with_context(|| {
                format!("loading layouts and constants from {}", data_dir.display())
            })?;
            let mut records = envs::alfred::read_records(&path)
                .with_context(|| format!("reading trajectories from {}", path.display()))?;
            if let Some(n) = limit {
                records.truncate(n);
            }
            anyhow::ensure!(
                !records.is_empty(),
                "no trajectories to replay: {}{} selects none",
                path.display(),
                limit.map_or_else(String::new, |n| format!(" with --limit {n}"))
            );
            let visibility = match visibility {
                VisibilityArg::Rendered => envs::sim::Visibility::Rendered,
                VisibilityArg::Geometric => envs::sim::Visibility::Geometric,
            };
            let sim =
                Simulator::new(statics.layouts, statics.constants).with_visibility(visibility);
            let bar = ProgressBar::new(records.len() as u64);
            bar.set_style(
                ProgressStyle::with_template(
                    "{elapsed_precise} [{bar:40}] {pos}/{len} trajectories {msg}",
                )?
                .progress_chars("=> "),
            );
            let report = replay::replay_records(&records, &sim, |_| bar.inc(1));
            bar.finish_and_clear();
            for f in &report.failures {
                let step = f.step.map_or_else(|| "-".to_string(), |s| s.to_string());
                eprintln!(
                    "FAIL {} ({}) step {step} {}: {}",
                    f.task, f.source, f.action, f.reason
                );
            }
            println!("{}", report.summary_line());
            if let Some(out) = json {
                let text = serde_json::to_string_pretty(&report)?;
                agent::files::write_atomic(&out, (text + "\n").as_bytes())?;
            }
        }
    }
    Ok(())
}

fn render(
    data_dir: &std::path::Path,
    data: Option<PathBuf>,
    task: &str,
    step: usize,
    interactions: bool,
    voxel_m: f32,
    out: &std::path::Path,
) -> Result<()> {
    let table_path = planner::semantic::bundled_path();
    let table = planner::SemanticTable::load(&table_path)?;
    let mut voxelizer = planner::Voxelizer::new(voxel_m)?;
    let mut memory = planner::SceneMemory::new(voxel_m)?;
    let path = data.unwrap_or_else(data::default_trajectories);
    let statics = StaticData::load(data_dir)?;
    let trajectory = data::find_trajectory(&path, task)?;
    let actions = expert_actions(&trajectory)?;
    anyhow::ensure!(
        step <= actions.len(),
        "--step {step} is past the end of {} ({} expert actions)",
        trajectory.task,
        actions.len()
    );
    let mut sim = Simulator::new(statics.layouts, statics.constants);
    sim.reset_trajectory(&trajectory)?;
    let mut written = 0;
    for (i, action) in actions.iter().enumerate() {
        let obs = sim.observe()?;
        memory
            .update(&voxelizer.voxelize(&planner::FramePoints::from_observation(&obs, &table)?))?;
        if interactions && action.is_interaction() {
            pictures::write_observation(out, &format!("step_{i:03}_"), &obs)?;
            written += 1;
        }
        if !interactions && i == step {
            break;
        }
        let outcome = sim.step(action)?;
        if let Some(f) = outcome.failure {
            eprintln!("step {i} {action}: {f}");
        }
    }
    // The frame after the last step (or at `step`) is part of what the agent has seen.
    let obs = sim.observe()?;
    if interactions || step == actions.len() {
        memory
            .update(&voxelizer.voxelize(&planner::FramePoints::from_observation(&obs, &table)?))?;
    }
    if !interactions {
        pictures::write_observation(out, "", &obs)?;
        written = 1;
    }
    let (w, h, rgb) = pictures::scene_topdown(&memory, &table, [obs.pose.x_m(), obs.pose.z_m()]);
    pictures::write_rgb(&out.join("scene_voxels.png"), w, h, &rgb)?;
    println!(
        "wrote {written} frame(s) and scene_voxels.png ({} voxels of {voxel_m} m) of {} to {}",
        memory.len(),
        trajectory.task,
        out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every flag of every command says what it does in `--help`.
    #[test]
    fn every_flag_has_help_text() {
        use clap::CommandFactory;
        let cli = Cli::command();
        let mut missing = Vec::new();
        for sub in cli.get_subcommands() {
            for arg in sub.get_arguments() {
                let id = arg.get_id().as_str();
                if id != "help" && id != "version" && arg.get_help().is_none() {
                    missing.push(format!("{} --{id}", sub.get_name()));
                }
            }
        }
        assert!(missing.is_empty(), "flags without help: {missing:?}");
    }
}
