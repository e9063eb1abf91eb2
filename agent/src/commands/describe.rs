//! `scene-llm describe`: the model's own "I saw" against the simulator's, on the start frame
//! and one other look-around frame of each trajectory.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use envs::Simulator;
use planner::data::inputs::episode_inputs;
use planner::saw::{SawReader, SawScores};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use agent::data::StaticData;
use agent::planning::SceneLlm;

/// `scene-llm describe`.
#[derive(clap::Args)]
pub struct DescribeArgs {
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
}

impl DescribeArgs {
    pub fn run(self, data_dir: Option<&Path>) -> Result<()> {
        let (statics, data) = super::statics_and_episodes(data_dir, self.data.clone())?;
        describe_scores(&statics, &data, &self)
    }
}

/// What `scene-llm describe` writes: the model's own "I saw" against the simulator's, on the
/// start frame and one other look-around frame of each trajectory.
#[derive(Serialize, Deserialize)]
pub struct SawReport {
    pub checkpoint: String,
    /// The format the checkpoint was trained on (the truth is written in it).
    pub saw: String,
    #[serde(flatten)]
    pub scores: SawScores,
}

fn describe_scores(statics: &StaticData, data: &Path, args: &DescribeArgs) -> Result<()> {
    let (checkpoint, limit, json, verbose) = (
        args.checkpoint.as_deref(),
        args.limit,
        args.json.as_deref(),
        args.verbose,
    );
    let dir = agent::data::checkpoint_or_bundled(checkpoint)?;
    let model = SceneLlm::load(&dir, &statics.constants)?;
    let state = model.card();
    let sim = Simulator::new(statics.layouts.clone(), statics.constants.clone());
    let inputs = episode_inputs(
        data,
        &sim,
        &statics.constants,
        limit,
        None,
        state.tokens,
        state.saw,
    )?;
    anyhow::ensure!(!inputs.is_empty(), "{}: no trajectories", data.display());
    let frames: Vec<(&Vec<f32>, &String)> = inputs
        .iter()
        .flat_map(|e| e.frames.iter().map(|(f, d)| (f, d)))
        .collect();
    let progress = planner::progress::bar(frames.len(), "frames described");
    let pairs = frames
        .par_iter()
        .map(|(features, truth)| {
            let own = model.describe(features)?;
            progress.inc(1);
            Ok((own, (*truth).clone()))
        })
        .collect::<Result<Vec<(String, String)>>>()?;
    progress.finish_and_clear();
    if verbose {
        for (own, truth) in &pairs {
            println!("model: {own}\ntruth: {truth}\n");
        }
    }
    let mut classes: Vec<String> = envs::classes::names().map(str::to_string).collect();
    classes.extend(["Floor", "Wall"].map(String::from));
    let reader = SawReader::new(classes.iter().map(String::as_str));
    let report = SawReport {
        checkpoint: dir.display().to_string(),
        saw: state.saw.name().to_string(),
        scores: SawScores::of(&reader, &pairs),
    };
    let s = &report.scores;
    println!(
        "\"I saw\" on {} frames ({} texts): object precision {:.3}, recall {:.3}, support \
         accuracy {}, exact {:.3}",
        s.frames,
        report.saw,
        s.object_precision,
        s.object_recall,
        s.support_accuracy.map_or_else(
            || "n/a (no object both texts name has a support)".to_string(),
            |a| format!("{a:.3}")
        ),
        s.exact
    );
    if let Some(path) = json {
        agent::files::write_atomic(
            path,
            (serde_json::to_string_pretty(&report)? + "\n").as_bytes(),
        )
        .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
