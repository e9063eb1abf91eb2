//! One logged episode re-executed into the viewer's data and frames.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use envs::alfred::{read_records, Constants, Layouts};
use envs::{Action, Env, Simulator};
use serde::Serialize;

use crate::episode::EpisodeResult;
use crate::episode_log::{read_log, LogLine};

/// The scene memory's footprint is drawn on the floor plan's own grid.
const SEEN_VOXEL_M: f32 = 0.25;

#[derive(Clone, Debug, Serialize)]
pub struct ViewStep {
    /// Index into [`EpisodeView::plan`] of the high-level step this action served.
    pub plan: usize,
    pub action: String,
    /// The interacted object, at interactions.
    pub object: Option<String>,
    pub failure: Option<String>,
    /// x, z (metres), heading (0 = +z, 1 = +x, 2 = −z, 3 = −x), horizon (degrees down).
    pub pose: (f64, f64, u8, i32),
    /// The "I saw" the planner read for this high-level step.
    pub saw: String,
    /// Whether `frames/ID/mask_NNNN.png` marks the interacted object.
    pub mask: bool,
}

#[derive(Clone, Debug, Serialize)]
pub struct ViewPlanStep {
    pub step: String,
    pub failure: Option<String>,
    /// The low-level steps it covers: `first .. first + count`.
    pub first: usize,
    pub count: usize,
}

#[derive(Clone, Debug, Serialize)]
pub struct ViewObject {
    pub class: String,
    pub id: String,
    pub x: f64,
    pub z: f64,
    /// Which parameter of the task it is an instance of (`object`, `destination`, …).
    pub role: String,
}

/// What the viewer shows of one episode (`episodes/ID.js`).
#[derive(Clone, Debug, Serialize)]
pub struct EpisodeView {
    pub id: String,
    pub task: String,
    pub repeat_idx: usize,
    pub planner: String,
    pub goal: String,
    pub result: EpisodeResult,
    pub plan: Vec<ViewPlanStep>,
    /// One per low-level action; frame k is the view before action k, frame `steps.len()` the
    /// view at the end.
    pub steps: Vec<ViewStep>,
    /// Navigable floor cells (x, z in metres, 0.25 m apart).
    pub cells: Vec<(f64, f64)>,
    pub grid_m: f64,
    /// The task's objects and receptacles at the start.
    pub objects: Vec<ViewObject>,
    /// Columns of the scene memory seen from above: x, z voxel index (× `seen_voxel_m`), and
    /// the first frame that saw it.
    pub seen: Vec<(i32, i32, usize)>,
    pub seen_voxel_m: f32,
    /// Steps whose re-execution differed from the log (pose or result), first few.
    pub mismatches: Vec<String>,
}

fn object_of(action: &Action) -> Option<&envs::ObjectId> {
    match action {
        Action::Pickup(o)
        | Action::Put(o)
        | Action::Open(o)
        | Action::Close(o)
        | Action::ToggleOn(o)
        | Action::ToggleOff(o)
        | Action::Slice(o) => Some(o),
        _ => None,
    }
}

/// Re-executes the log at `log` in a fresh simulator, writing its frames under
/// `out/frames/ID/` and its data as `out/episodes/ID.js`.
pub fn write_episode(
    log: &Path,
    out: &Path,
    layouts: Arc<Layouts>,
    constants: Arc<Constants>,
    table: &planner::SemanticTable,
) -> Result<EpisodeView> {
    let lines = read_log(log)?;
    let Some(LogLine::Episode {
        data,
        task,
        repeat_idx,
        planner,
        goal_instruction,
    }) = lines.first()
    else {
        bail!("{}: the first line is not an episode header", log.display());
    };
    let Some(LogLine::Result { result }) = lines.last() else {
        bail!("{}: no result line; the log is incomplete", log.display());
    };
    let records = read_records(Path::new(data))
        .with_context(|| format!("{}: reading its data file {data}", log.display()))?;
    let trajectory = records
        .iter()
        .map(|r| r.parse())
        .find(|t| t.as_ref().is_ok_and(|t| &t.task == task))
        .with_context(|| format!("{}: task {task} is not in {data}", log.display()))??;
    let id = super::episode_id(task, *repeat_idx);
    let frames = out.join("frames").join(&id);
    std::fs::create_dir_all(&frames).with_context(|| format!("creating {}", frames.display()))?;
    let mut sim = Simulator::new(layouts, constants);
    sim.reset_trajectory(&trajectory)?;

    // The task's parameters, found among the objects at the start.
    let mut objects = Vec::new();
    if let Some(p) = &trajectory.pddl_params {
        let roles = [
            ("object", &p.object_target),
            ("destination", &p.parent_target),
            ("movable receptacle", &p.mrecep_target),
            ("lamp", &p.toggle_target),
        ];
        for o in &sim.world_state()?.objects {
            for (role, class) in roles {
                if !class.is_empty() && o.object_type.eq_ignore_ascii_case(class) {
                    objects.push(ViewObject {
                        class: o.object_type.clone(),
                        id: o.id.to_string(),
                        x: o.position[0],
                        z: o.position[2],
                        role: role.to_string(),
                    });
                }
            }
        }
    }

    let mut voxelizer = planner::Voxelizer::new(SEEN_VOXEL_M)?;
    let mut seen: BTreeMap<(i32, i32), usize> = BTreeMap::new();
    let mut frame = |sim: &Simulator, k: usize, object: Option<&envs::ObjectId>| -> Result<bool> {
        let obs = sim.observe()?;
        let f = &obs.frame;
        let name = |kind: &str| frames.join(format!("{kind}_{k:04}.png"));
        crate::pictures::write_rgb(&name("rgb"), f.width, f.height, &f.rgb)?;
        crate::pictures::write_rgb(
            &name("depth"),
            f.width,
            f.height,
            &crate::pictures::depth_rgb(f),
        )?;
        crate::pictures::write_rgb(
            &name("seg"),
            f.width,
            f.height,
            &crate::pictures::segmentation_rgb(&obs),
        )?;
        let points = planner::FramePoints::from_observation(&obs, table)?;
        for key in voxelizer.voxelize(&points).keys {
            seen.entry((key[0], key[2])).or_insert(k);
        }
        let mut masked = false;
        if let Some(target) = object {
            let hit: Vec<bool> = f
                .instance
                .iter()
                .map(|&i| {
                    obs.instances
                        .get(i as usize)
                        .and_then(|inst| inst.object.as_ref())
                        == Some(target)
                })
                .collect();
            if hit.iter().any(|&h| h) {
                crate::pictures::write_mask(&name("mask"), f.width, f.height, &hit)?;
                masked = true;
            }
        }
        Ok(masked)
    };

    let mut plan: Vec<ViewPlanStep> = Vec::new();
    let mut steps: Vec<ViewStep> = Vec::new();
    let mut mismatches = Vec::new();
    let mut open: Option<usize> = None;
    for line in &lines {
        match line {
            LogLine::Step {
                index,
                high_level_step,
                saw,
                pose,
                action,
                failure,
            } => {
                let p = match open {
                    Some(p) if plan[p].step == *high_level_step => p,
                    _ => {
                        plan.push(ViewPlanStep {
                            step: high_level_step.clone(),
                            failure: None,
                            first: steps.len(),
                            count: 0,
                        });
                        plan.len() - 1
                    }
                };
                open = Some(p);
                let now = sim.agent_pose().context("the simulator lost its agent")?;
                if now != *pose && mismatches.len() < 10 {
                    mismatches.push(format!("step {index}: pose {now:?}, the log has {pose:?}"));
                }
                let object = object_of(action);
                let mask = frame(&sim, steps.len(), object)?;
                let outcome = sim.step(action)?;
                if outcome.failure != *failure && mismatches.len() < 10 {
                    mismatches.push(format!(
                        "step {index} {action}: {:?}, the log has {failure:?}",
                        outcome.failure
                    ));
                }
                plan[p].count += 1;
                steps.push(ViewStep {
                    plan: p,
                    action: action.name().to_string(),
                    object: object.map(ToString::to_string),
                    failure: failure.as_ref().map(ToString::to_string),
                    pose: (pose.x_m(), pose.z_m(), pose.heading, pose.horizon_deg),
                    saw: saw.clone(),
                    mask,
                });
            }
            LogLine::HighLevel { step, failure } => {
                // A step that ended before any action of its own still appears in the plan.
                let p = match open {
                    Some(p) if plan[p].step == *step => p,
                    _ => {
                        plan.push(ViewPlanStep {
                            step: step.clone(),
                            failure: None,
                            first: steps.len(),
                            count: 0,
                        });
                        plan.len() - 1
                    }
                };
                plan[p].failure = failure.clone();
                open = None;
            }
            LogLine::Episode { .. } | LogLine::Result { .. } => {}
        }
    }
    frame(&sim, steps.len(), None)?;
    let grid = envs::geometry::GRID_M;
    let view = EpisodeView {
        id: id.clone(),
        task: task.clone(),
        repeat_idx: *repeat_idx,
        planner: planner.clone(),
        goal: goal_instruction.clone(),
        result: result.clone(),
        plan,
        steps,
        cells: sim
            .navigable_cells()
            .iter()
            .map(|c| (f64::from(c.0) * grid, f64::from(c.1) * grid))
            .collect(),
        grid_m: grid,
        objects,
        seen: seen.into_iter().map(|((x, z), k)| (x, z, k)).collect(),
        seen_voxel_m: SEEN_VOXEL_M,
        mismatches,
    };
    let episodes = out.join("episodes");
    std::fs::create_dir_all(&episodes)
        .with_context(|| format!("creating {}", episodes.display()))?;
    crate::files::write_atomic(
        &episodes.join(format!("{id}.js")),
        super::data_script(&format!("episode:{id}"), &view)?.as_bytes(),
    )?;
    Ok(view)
}
