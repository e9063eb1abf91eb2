//! `scene-llm replay`: the expert's actions (or an episode log) re-executed in the built-in
//! simulator, with ALFRED's goal conditions checked at the end.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};

use agent::data::{self, StaticData};
use agent::replay;

use super::VisibilityArg;
use envs::Simulator;

/// `scene-llm replay`.
#[derive(clap::Args)]
pub struct ReplayArgs {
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
}

impl ReplayArgs {
    pub fn run(self, data_dir: Option<&Path>) -> Result<()> {
        replay(&super::data_dir(data_dir)?, self)
    }
}

fn replay(data_dir: &Path, args: ReplayArgs) -> Result<()> {
    let ReplayArgs {
        data,
        limit,
        json,
        visibility,
        log,
        frames,
    } = args;
    let visibility = visibility.rule();

    if let Some(out) = &json {
        agent::files::check_output_file(out, "--json")?;
    }
    if let Some(dir) = &frames {
        agent::files::check_output_dir(dir, "--frames")?;
    }
    if let Some(log) = log {
        let statics = StaticData::load(data_dir)?;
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
            "{}: {} logged actions re-executed{}; goal conditions {}/{} (log: {}/{}); {}",
            r.task,
            r.steps,
            if r.path_len_agent > r.steps {
                format!(
                    " (the episode took {} steps: the other {} are look-around turns, which end \
                     where they start and are not logged)",
                    r.path_len_agent,
                    r.path_len_agent - r.steps
                )
            } else {
                String::new()
            },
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
    let path = data.unwrap_or_else(|| data_dir.join(data::VALID_SEEN));
    let statics = StaticData::load(data_dir)
        .with_context(|| format!("loading layouts and constants from {}", data_dir.display()))?;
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
    let sim = Simulator::new(statics.layouts, statics.constants).with_visibility(visibility);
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
    Ok(())
}
