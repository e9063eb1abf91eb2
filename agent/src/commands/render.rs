//! `scene-llm render`: PNGs of what the agent sees at a step of an expert replay.

use std::path::{Path, PathBuf};

use anyhow::Result;

use agent::data::{self, StaticData};
use agent::pictures;
use envs::alfred::expert_actions;
use envs::{Env, Simulator};

/// `scene-llm render`.
#[derive(clap::Args)]
pub struct RenderArgs {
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
}

impl RenderArgs {
    pub fn run(self, data_dir: Option<&Path>) -> Result<()> {
        render(
            &super::data_dir(data_dir)?,
            self.data,
            &self.task,
            self.step,
            self.interactions,
            self.voxel,
            &self.out,
        )
    }
}

fn render(
    data_dir: &Path,
    data: Option<PathBuf>,
    task: &str,
    step: usize,
    interactions: bool,
    voxel_m: f32,
    out: &Path,
) -> Result<()> {
    agent::files::check_output_dir(out, "--out")?;
    let table_path = envs::bundled::SEMANTIC.require()?;
    let table = planner::SemanticTable::load(&table_path)?;
    let mut voxelizer = planner::Voxelizer::new(voxel_m)?;
    let mut memory = planner::SceneMemory::new(voxel_m)?;
    let path = data.unwrap_or_else(|| data_dir.join(data::VALID_SEEN));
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
