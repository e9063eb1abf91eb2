//! The `scene-llm` command line.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};

mod commands;

use commands::{demo, describe, eval, paths, plan, render, replay_cmd, serve, tasks, train, view};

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
    Tasks(tasks::TasksArgs),
    /// Write a static viewer (open its index.html from disk) of episode logs: every step's RGB,
    /// depth and instance frames re-rendered from the log, the top-down map, the plan and the
    /// "I saw"; with --results, an index of the whole run, sortable and filterable.
    View(view::ViewArgs),
    /// Replay the expert's low-level actions of every trajectory in the built-in simulator and
    /// check ALFRED's goal conditions at the end.
    Replay(replay_cmd::ReplayArgs),
    /// Train Scene-LLM: stage 1 (projection only) on frame–language pairs, stage 2 (the LLM
    /// too: tiny whole, a pretrained backbone by LoRA) on planning and frame pairs from expert
    /// data; resumes when OUT already holds a checkpoint.
    Train(train::TrainArgs),
    /// Draw DIR/loss.png from DIR/loss.csv and DIR/valid.csv (a training folder or a bundled
    /// checkpoint): each step's loss, its running mean and the validation loss, log scale.
    Chart {
        /// The folder.
        dir: PathBuf,
    },
    /// Static high-level planning: each episode's whole plan from the initial state, scored by
    /// exact match (HLP) against the ground truth.
    Plan(plan::PlanArgs),
    /// Score the model's own "I saw" against the simulator's on the start frame and one other
    /// look-around frame of each trajectory: object precision and recall, support accuracy.
    Describe(describe::DescribeArgs),
    /// Run ALFRED episodes with the agent loop (Scene-LLM or the oracle plan) and the
    /// low-level controller; every finished episode is appended to the results file at once.
    Eval(eval::EvalArgs),
    /// A step-by-step planning demo of one episode: "I saw", the next step, its low-level
    /// actions and the goal conditions met so far.
    Demo(demo::DemoArgs),
    /// A live planning demo in the browser: choose a task, type an instruction, and watch
    /// each high-level step (frames, map, "I saw", Next-step, actions) as it happens; Run,
    /// Step, Pause, Reset, two planners side by side.
    Serve(serve::ServeArgs),
    /// Merge the results files of shards of one evaluation and print the summary.
    Merge(eval::MergeArgs),
    /// Write PNGs (RGB, depth, instance segmentation) of what the agent sees at a step of a
    /// trajectory's expert replay.
    Render(render::RenderArgs),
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
    planner::model::pin_thread_count();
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
    let data_dir = cli.data_dir.as_deref();
    match cli.command {
        Command::Paths => {
            paths::paths(data_dir);
            Ok(())
        }
        Command::Tasks(args) => args.run(data_dir),
        Command::View(args) => args.run(data_dir),
        Command::Replay(args) => args.run(data_dir),
        Command::Train(args) => args.run(data_dir),
        Command::Chart { dir } => {
            agent::loss_chart::write(&dir)?;
            println!("wrote {}", dir.join("loss.png").display());
            Ok(())
        }
        Command::Plan(args) => args.run(data_dir),
        Command::Describe(args) => args.run(data_dir),
        Command::Eval(args) => args.run(data_dir),
        Command::Demo(args) => args.run(data_dir),
        Command::Serve(args) => args.run(data_dir),
        Command::Merge(args) => args.run(),
        Command::Render(args) => args.run(data_dir),
    }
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
