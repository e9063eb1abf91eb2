//! The `scene-llm` commands, one module each: its flags (a `clap::Args` struct) and a thin
//! layer over the `agent` and `planner` libraries. `main.rs` only dispatches.

use std::path::{Path, PathBuf};

pub mod demo;
pub mod describe;
pub mod eval;
pub mod paths;
pub mod plan;
pub mod render;
pub mod replay_cmd;
pub mod serve;
pub mod tasks;
pub mod train;
pub mod view;

/// `--goal-parser-from`'s encoder and parser, read before the model so that a folder without
/// a parser is named at once.
pub fn borrowed_goal_reader(
    dir: Option<&Path>,
) -> anyhow::Result<Option<planner::scene_llm::GoalReader>> {
    use anyhow::Context;
    dir.map(|d| {
        planner::scene_llm::GoalReader::load(d)
            .with_context(|| format!("--goal-parser-from {}", d.display()))
    })
    .transpose()
}

/// `--data-dir`, or the bundled ALFRED folder.
pub fn data_dir(given: Option<&Path>) -> anyhow::Result<PathBuf> {
    Ok(agent::data::data_dir_or_bundled(given)?)
}

/// `--data FILE`, or the bundled valid_seen in the data folder.
pub fn episodes_file(data: Option<PathBuf>, data_dir: &Path) -> PathBuf {
    data.unwrap_or_else(|| data_dir.join(agent::data::VALID_SEEN))
}

/// The data folder's layouts and constants, and the episodes to read (`--data`, or the folder's
/// valid_seen): what every command that runs episodes starts from.
pub fn statics_and_episodes(
    data_dir: Option<&Path>,
    data: Option<PathBuf>,
) -> anyhow::Result<(agent::data::StaticData, PathBuf)> {
    let dir = self::data_dir(data_dir)?;
    Ok((
        agent::data::StaticData::load(&dir)?,
        episodes_file(data, &dir),
    ))
}

/// Which episodes `eval` and `plan` run (an episode: a trajectory under one annotation).
#[derive(clap::Args)]
pub struct ChooseArgs {
    /// Only the first N episodes, in the file's order (sorted by task type, so a small N is
    /// one type; --sample spreads over all).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// N episodes stratified by task type (each type's share of the file), drawn by --seed.
    #[arg(long, conflicts_with = "episodes")]
    pub sample: Option<usize>,
    /// The draw of --sample.
    #[arg(long, default_value_t = 0, requires = "sample")]
    pub seed: u64,
    /// Run only episodes i, i + n, i + 2n, … of those chosen (`i/n`).
    #[arg(long, value_parser = eval::parse_shard)]
    pub shard: Option<(usize, usize)>,
}

impl ChooseArgs {
    pub fn selection(&self) -> agent::eval::Selection {
        agent::eval::Selection {
            first: self.episodes,
            sample: self.sample,
            seed: self.seed,
            shard: self.shard,
        }
    }
}

/// The built-in simulator's rule for when an interaction target counts as visible.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum VisibilityArg {
    Rays,
    Rendered,
    Geometric,
}

impl VisibilityArg {
    pub fn rule(self) -> envs::sim::Visibility {
        match self {
            VisibilityArg::Rays => envs::sim::Visibility::Rays,
            VisibilityArg::Rendered => envs::sim::Visibility::Rendered,
            VisibilityArg::Geometric => envs::sim::Visibility::Geometric,
        }
    }
}
