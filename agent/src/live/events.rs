//! What the page hears of an episode, as server-sent events: its start, each step chosen, each
//! step done (with its pictures as PNG data URLs, so the server keeps none), and its end.

use anyhow::Result;
use serde::Serialize;

use crate::episode::{EpisodeResult, StepView};

#[derive(Clone, Debug, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Event {
    Start(StartInfo),
    /// A step was chosen; the body executes it next.
    Plan {
        n: usize,
        saw: String,
        step: String,
    },
    Step(Box<StepInfo>),
    End(EndInfo),
    /// The episode could not go on (its scene, the model); the stream ends after it.
    Error {
        message: String,
    },
}

#[derive(Clone, Debug, Serialize)]
pub struct StartInfo {
    pub id: String,
    pub task: String,
    pub repeat: usize,
    pub task_type: String,
    pub planner: String,
    /// The instruction the planner reads.
    pub goal: String,
    /// The annotation's own instruction: what success is judged on.
    pub annotation: String,
    /// The instruction is the user's own, not the annotation's.
    pub own_instruction: bool,
    pub goal_conditions_total: usize,
}

#[derive(Clone, Debug, Serialize)]
pub struct ActionInfo {
    pub action: String,
    pub failure: Option<String>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Frames {
    pub rgb: String,
    pub depth: String,
    pub seg: String,
    pub map: String,
}

#[derive(Clone, Debug, Serialize)]
pub struct StepInfo {
    pub n: usize,
    pub saw: String,
    pub step: String,
    /// Why the step failed, if it did.
    pub failure: Option<String>,
    pub actions: Vec<ActionInfo>,
    pub goal_conditions_met: usize,
    pub goal_conditions_total: usize,
    /// x, z (metres), heading (0 = +z … 3 = −x), horizon (degrees down) after the step.
    pub pose: (f64, f64, u8, i32),
    /// Voxels in the scene memory (0 for a planner without one).
    pub memory_voxels: usize,
    pub frames: Frames,
    /// Since the episode started.
    pub seconds: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct EndInfo {
    pub success: bool,
    pub goal_conditions_met: usize,
    pub goal_conditions_total: usize,
    pub ended_because: String,
    pub high_level_steps: usize,
    pub path_len_agent: usize,
    pub path_len_expert: usize,
    pub failed_actions: usize,
    pub seconds: f64,
    /// Where the page opens the episode in `scene-llm view`'s viewer: this folder, at this
    /// episode (`#episode=`).
    pub view: String,
    pub view_episode: String,
}

impl Event {
    fn name(&self) -> &'static str {
        match self {
            Event::Start(_) => "start",
            Event::Plan { .. } => "plan",
            Event::Step(_) => "step",
            Event::End(_) => "end",
            Event::Error { .. } => "error",
        }
    }

    /// The event in the `text/event-stream` format (JSON holds no raw newline).
    pub fn to_sse(&self) -> Result<String> {
        Ok(format!(
            "event: {}\ndata: {}\n\n",
            self.name(),
            serde_json::to_string(self)?
        ))
    }

    pub fn is_last(&self) -> bool {
        matches!(self, Event::End(_) | Event::Error { .. })
    }
}

fn data_url(width: usize, height: usize, rgb: &[u8]) -> Result<String> {
    Ok(format!(
        "data:image/png;base64,{}",
        base64::encode(crate::pictures::png_bytes(width, height, rgb)?)
    ))
}

/// The step the hook saw, with its four pictures.
pub fn step_info(n: usize, v: &StepView<'_>, seconds: f64) -> Result<StepInfo> {
    let f = &v.obs.frame;
    let path: Vec<envs::geometry::Cell> = v
        .actions
        .iter()
        .map(|a| a.pose_before.cell)
        .chain([v.obs.pose.cell])
        .collect();
    let memory = memory_cells(v.memory);
    let (mw, mh, map) = crate::pictures::controller_map(v.map, &memory, &path, v.obs.pose);
    let pose = v.obs.pose;
    Ok(StepInfo {
        n,
        saw: v.record.saw.clone(),
        step: v.record.step.clone(),
        failure: v.record.failure.clone(),
        actions: v
            .record
            .actions
            .iter()
            .map(|a| ActionInfo {
                action: a.action.to_string(),
                failure: a.failure.as_ref().map(ToString::to_string),
            })
            .collect(),
        goal_conditions_met: v.progress.met,
        goal_conditions_total: v.progress.total,
        pose: (pose.x_m(), pose.z_m(), pose.heading, pose.horizon_deg),
        memory_voxels: v.memory.map_or(0, planner::SceneMemory::len),
        frames: Frames {
            rgb: data_url(f.width, f.height, &f.rgb)?,
            depth: data_url(f.width, f.height, &crate::pictures::depth_rgb(f))?,
            seg: data_url(f.width, f.height, &crate::pictures::segmentation_rgb(v.obs))?,
            map: data_url(mw, mh, &map)?,
        },
        seconds,
    })
}

/// The floor cells under the scene memory's voxels.
fn memory_cells(memory: Option<&planner::SceneMemory>) -> Vec<envs::geometry::Cell> {
    let Some(m) = memory else {
        return Vec::new();
    };
    let r = f64::from(m.resolution_m());
    let mut cells: Vec<envs::geometry::Cell> = m
        .tokens()
        .iter()
        .map(|(k, _)| {
            crate::controller::map::cell_of(
                (f64::from(k[0]) + 0.5) * r,
                (f64::from(k[2]) + 0.5) * r,
            )
        })
        .collect();
    cells.sort_unstable();
    cells.dedup();
    cells
}

pub fn end_info(
    result: &EpisodeResult,
    high_level_steps: usize,
    view: String,
    view_episode: String,
) -> EndInfo {
    EndInfo {
        success: result.success,
        goal_conditions_met: result.goal_conditions_met,
        goal_conditions_total: result.goal_conditions_total,
        ended_because: result.ended_because.to_string(),
        high_level_steps,
        path_len_agent: result.path_len_agent,
        path_len_expert: result.path_len_expert,
        failed_actions: result.fails,
        seconds: result.seconds,
        view,
        view_episode,
    }
}
