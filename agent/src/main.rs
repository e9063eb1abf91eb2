//! The `scene-llm` command line.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};

use agent::data::{self, StaticData};

mod commands;

use commands::{demo, eval, learning, paths, render, replay_cmd, tasks, view};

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
    /// Print which bundled files (ALFRED data, model, semantic table, goal encoder) this binary
    /// uses, how it found them, and how to point it at others.
    Paths,
    /// List the tasks of an episodes file (those containing PATTERN), for `demo --task` and
    /// `render --task`.
    Tasks {
        /// Show only task names that contain this.
        pattern: Option<String>,
        /// Episodes (default: the bundled valid_seen).
        #[arg(long)]
        data: Option<PathBuf>,
    },
    /// Write a static viewer (open its index.html from disk) of episode logs: every step's RGB,
    /// depth and instance frames re-rendered from the log, the top-down map, the plan and the
    /// "I saw"; with --results, an index of the whole run, sortable and filterable.
    View {
        /// An `eval --logs` folder, or one episode log.
        #[arg(long)]
        logs: Option<PathBuf>,
        /// A results file: the run's index; its episodes with a log link to their steps.
        #[arg(long)]
        results: Option<PathBuf>,
        /// The viewer's folder (created; existing viewer files in it are replaced).
        #[arg(long)]
        out: PathBuf,
        /// Also write each logged episode as an animated GIF (gifs/ID.gif).
        #[arg(long)]
        gif: bool,
        /// Then serve the viewer over HTTP (default 127.0.0.1:8000; port 0 picks a free one);
        /// without --logs or --results, serve a viewer written before.
        #[arg(long, num_args = 0..=1, default_missing_value = "127.0.0.1:8000", value_name = "ADDR")]
        serve: Option<String>,
    },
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
        /// How interaction targets count as visible: `rays` (THOR's ray casts to points on the
        /// target, the simulator's rule), `rendered` (a pixel of the target in a rendered frame;
        /// the earlier rule) or `geometric` (view frustum and reach only; no occlusion).
        #[arg(long, default_value = "rays")]
        visibility: VisibilityArg,
        /// Instead of the expert: re-execute an episode log written by `eval --logs` and check
        /// that it reaches the same outcome.
        #[arg(long)]
        log: Option<PathBuf>,
        /// With --log: write every frame and a top-down map of the path here.
        #[arg(long, requires = "log")]
        frames: Option<PathBuf>,
    },
    /// Train Scene-LLM: stage 1 (projection only) on frame–language pairs, stage 2 (the LLM
    /// too: tiny whole, a pretrained backbone by LoRA) on planning and frame pairs from expert
    /// data; resumes when OUT already holds a checkpoint.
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
        /// Peak learning rate (AdamW; default 1e-3). A resumed run keeps the one it ran with
        /// unless this changes it.
        #[arg(long)]
        lr: Option<f64>,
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
        /// Add up to N more frame–language pairs per train trajectory: the frame after each
        /// of the expert's interactions (new states: open, sliced, in the hand), then more
        /// look-around frames (beside the two every trajectory gives).
        #[arg(long, default_value_t = 0)]
        frame_steps: usize,
        /// Percent of a stage-2 batch given to frame–language pairs.
        #[arg(long, default_value_t = 15, value_parser = clap::value_parser!(u64).range(1..100))]
        frame_share: u64,
        /// Fit the goal parser (small heads over the goal tokens' states naming the task type,
        /// object, destination and movable receptacle) and write its sentence into every
        /// planning prompt (` Goal: put a hot apple in the fridge.`); needs --goal-tokens.
        #[arg(long, requires = "goal_tokens")]
        goal_parse: bool,
        #[command(flatten)]
        backbone: learning::BackboneArgs,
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
        #[command(flatten)]
        choose: ChooseArgs,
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
        /// Let the decoder choose any valid step, even one that leaves the goal parser's
        /// reading (as `eval --no-goal-constraint`).
        #[arg(long)]
        no_goal_constraint: bool,
        /// Keep the model's place before each pickup even where the look-around showed the
        /// object resting elsewhere (as `eval --no-seen-places`).
        #[arg(long)]
        no_seen_places: bool,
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
        #[command(flatten)]
        choose: ChooseArgs,
        /// Who plans the high-level steps.
        #[arg(long, value_enum, default_value = "scene-llm")]
        planner: eval::LoopPlanner,
        /// Checkpoint folder (default: the bundled data/model).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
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
        env: eval::EnvKind,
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
        planner: eval::LoopPlanner,
        /// Checkpoint folder (default: the bundled data/model).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// Also write the episode's viewer here (`scene-llm view`; its log is DIR/log.jsonl).
        #[arg(long, value_name = "DIR")]
        view: Option<PathBuf>,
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
        /// Merge although shards are missing, short of episodes or overlap (each is named,
        /// and listed in the summary as merge_problems); without it such a merge is refused.
        #[arg(long)]
        force: bool,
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
        #[arg(long, default_value_t = 0, conflicts_with = "interactions")]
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

/// Which episodes `eval` and `plan` run (an episode: a trajectory under one annotation).
#[derive(clap::Args)]
struct ChooseArgs {
    /// Only the first N episodes, in the file's order (sorted by task type, so a small N is
    /// one type; --sample spreads over all).
    #[arg(long)]
    episodes: Option<usize>,
    /// N episodes stratified by task type (each type's share of the file), drawn by --seed.
    #[arg(long, conflicts_with = "episodes")]
    sample: Option<usize>,
    /// The draw of --sample.
    #[arg(long, default_value_t = 0, requires = "sample")]
    seed: u64,
    /// Run only episodes i, i + n, i + 2n, … of those chosen (`i/n`).
    #[arg(long, value_parser = eval::parse_shard)]
    shard: Option<(usize, usize)>,
}

impl ChooseArgs {
    fn selection(&self) -> agent::eval::Selection {
        agent::eval::Selection {
            first: self.episodes,
            sample: self.sample,
            seed: self.seed,
            shard: self.shard,
        }
    }
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum VisibilityArg {
    Rays,
    Rendered,
    Geometric,
}

impl VisibilityArg {
    fn rule(self) -> envs::sim::Visibility {
        match self {
            VisibilityArg::Rays => envs::sim::Visibility::Rays,
            VisibilityArg::Rendered => envs::sim::Visibility::Rendered,
            VisibilityArg::Geometric => envs::sim::Visibility::Geometric,
        }
    }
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

/// An error and its causes on one line, each cause once: a cause whose text the message
/// already holds (`cannot read X: No such file`) is not repeated.
fn error_line(error: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in error.chain() {
        let text = cause.to_string();
        if line.contains(&text) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&text);
    }
    line
}

fn main() -> std::process::ExitCode {
    quiet_on_broken_pipe();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            if let Some(stop) = e.downcast_ref::<agent::interrupt::Interrupted>() {
                // The shell's status for SIGINT: the run stopped where it may go on.
                eprintln!("{stop}");
                return std::process::ExitCode::from(130);
            }
            eprintln!("error: {}", error_line(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    let data_dir = || data::data_dir_or_bundled(cli.data_dir.as_deref());
    match cli.command {
        Command::Paths => paths::paths(cli.data_dir.as_deref()),
        Command::Tasks { pattern, data } => {
            let data = match data {
                Some(d) => d,
                None => data_dir()?.join(data::VALID_SEEN),
            };
            tasks::tasks(&data, pattern.as_deref())?;
        }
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
            frame_steps,
            frame_share,
            goal_parse,
            backbone,
        } => {
            let data_dir = data_dir()?;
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
                frame_steps,
                frame_share,
                goal_parse,
                backbone,
            };
            learning::train(&statics, &args)?;
        }
        Command::Plan {
            data,
            planner,
            checkpoint,
            choose,
            json,
            verbose,
            goals,
            beam,
            true_description,
            no_goal_constraint,
            no_seen_places,
        } => {
            let data_dir = data_dir()?;
            let statics = StaticData::load(&data_dir)?;
            let data = data.unwrap_or_else(|| data_dir.join(data::VALID_SEEN));
            anyhow::ensure!(beam >= 1, "--beam must be at least 1");
            // The symbolic planner reads the goal's parameters: it has no beams, no "I saw"
            // and no checkpoint, so these would be ignored.
            if planner == learning::PlannerKind::Symbolic {
                for (given, flag) in [
                    (beam > 1, "--beam"),
                    (true_description, "--true-description"),
                    (checkpoint.is_some(), "--checkpoint"),
                    (no_goal_constraint, "--no-goal-constraint"),
                    (no_seen_places, "--no-seen-places"),
                ] {
                    anyhow::ensure!(
                        !given,
                        "{flag} does not apply to --planner symbolic (it plans from the goal's \
                         parameters, with no model)"
                    );
                }
            }
            learning::plan(
                &statics,
                &data,
                &learning::PlanOptions {
                    kind: planner,
                    checkpoint: checkpoint.as_deref(),
                    selection: choose.selection(),
                    json: json.as_deref(),
                    verbose,
                    goals: goals.as_deref(),
                    beam,
                    true_description,
                    goal_constraint: !no_goal_constraint,
                    seen_places: !no_seen_places,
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
            let data_dir = data_dir()?;
            let statics = StaticData::load(&data_dir)?;
            let data = data.unwrap_or_else(|| data_dir.join(data::VALID_SEEN));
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
            choose,
            planner,
            checkpoint,
            workers,
            results,
            resume,
            keep_errors,
            json,
            no_egocentric_update,
            no_scene_update,
            no_goal_constraint,
            no_seen_places,
            logs,
            env,
            thor_config,
            thor_executable,
            visibility,
        } => {
            // Each worker runs whole episodes: its model queries (small matrices, one token at a
            // time) go faster on its own thread than split across cores every other worker also
            // uses — 1.5× on the bundled valid_seen with 2 workers on 2 cores. candle reads this
            // variable at each matmul; set here before any worker starts. A user's value wins.
            if workers > 1 && std::env::var_os("RAYON_NUM_THREADS").is_none() {
                std::env::set_var("RAYON_NUM_THREADS", "1");
            }
            let backend = eval::backend(
                env,
                thor_config.as_deref(),
                thor_executable.as_deref(),
                visibility.rule(),
            )?;
            let data_dir = data_dir()?;
            let statics = StaticData::load(&data_dir)?;
            let results = results.unwrap_or_else(|| {
                let mut name = match planner {
                    eval::LoopPlanner::SceneLlm => "scene-llm".to_string(),
                    eval::LoopPlanner::Oracle => "oracle".to_string(),
                };
                if no_egocentric_update {
                    name.push_str("-no-ego");
                }
                if no_scene_update {
                    name.push_str("-no-scene");
                }
                if no_goal_constraint {
                    name.push_str("-no-goal-constraint");
                }
                if no_seen_places {
                    name.push_str("-no-seen-places");
                }
                if env == eval::EnvKind::Thor {
                    name.push_str("-thor");
                }
                if let Some(n) = choose.sample {
                    name.push_str(&format!("-sample-{n}-seed-{}", choose.seed));
                }
                if let Some((i, n)) = choose.shard {
                    name.push_str(&format!("-shard-{i}-{n}"));
                }
                PathBuf::from("runs/eval").join(name + ".jsonl")
            });
            let args = eval::EvalArgs {
                data: data.unwrap_or_else(|| data_dir.join(data::VALID_SEEN)),
                selection: choose.selection(),
                planner,
                checkpoint,
                workers,
                results,
                resume,
                keep_errors,
                json,
                logs,
                options: agent::episode::LoopOptions {
                    egocentric_update: !no_egocentric_update,
                    scene_update: !no_scene_update,
                    goal_constraint: !no_goal_constraint && planner == eval::LoopPlanner::SceneLlm,
                    seen_places: !no_seen_places && planner == eval::LoopPlanner::SceneLlm,
                    ..Default::default()
                },
                backend,
            };
            eval::eval(&statics, &args)?;
        }
        Command::Demo {
            data,
            task,
            repeat,
            goal,
            planner,
            checkpoint,
            view,
        } => {
            let data_dir = data_dir()?;
            let statics = StaticData::load(&data_dir)?;
            demo::demo(
                &statics,
                &demo::DemoArgs {
                    data: data.unwrap_or_else(|| data_dir.join(data::VALID_SEEN)),
                    task,
                    repeat_idx: repeat,
                    goal,
                    planner,
                    checkpoint,
                    view,
                },
            )?;
        }
        Command::View {
            logs,
            results,
            out,
            gif,
            serve,
        } => {
            let statics = StaticData::load(&data_dir()?)?;
            view::view(
                &statics,
                &view::ViewArgs {
                    logs: logs.as_deref(),
                    results: results.as_deref(),
                    out: &out,
                    gif,
                    serve: serve.as_deref(),
                },
            )?;
        }
        Command::Merge {
            inputs,
            out,
            json,
            force,
        } => {
            eval::merge_cmd(&inputs, &out, json.as_deref(), force)?;
        }
        Command::Render {
            data,
            task,
            step,
            interactions,
            voxel,
            out,
        } => render::render(&data_dir()?, data, &task, step, interactions, voxel, &out)?,
        Command::Replay {
            data,
            limit,
            json,
            visibility,
            log,
            frames,
        } => replay_cmd::replay(
            &data_dir()?,
            replay_cmd::ReplayArgs {
                data,
                limit,
                json,
                visibility: visibility.rule(),
                log,
                frames,
            },
        )?,
    }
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
