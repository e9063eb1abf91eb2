//! One logged episode re-executed into the viewer's data and frames.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use envs::alfred::{Constants, Layouts};
use envs::{Env, Simulator};
use serde::Serialize;

use crate::episode::EpisodeResult;
use crate::episode_log::{open_log, reexecute, LogLine};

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
    /// `gifs/ID.gif`, the episode as an animated GIF, was written.
    pub gif: bool,
}

/// The episode as an animated GIF: RGB, depth and instances side by side at each step, over a
/// strip that shows how far the episode is (interactions amber, failed actions red).
struct Gif {
    encoder: gif::Encoder<std::io::BufWriter<std::fs::File>>,
    path: std::path::PathBuf,
}

/// Height of the progress strip under the frames.
const STRIP: usize = 10;

impl Gif {
    fn create(path: std::path::PathBuf, frame_w: usize, frame_h: usize) -> Result<Gif> {
        let file =
            std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        let (w, h) = (
            u16::try_from(3 * frame_w).context("frames too wide for a GIF")?,
            u16::try_from(frame_h + STRIP).context("frames too tall for a GIF")?,
        );
        let mut encoder = gif::Encoder::new(std::io::BufWriter::new(file), w, h, &[])
            .with_context(|| format!("writing {}", path.display()))?;
        encoder
            .set_repeat(gif::Repeat::Infinite)
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(Gif { encoder, path })
    }

    /// One step: the three pictures (each `w × h` RGB) and the strip's marks (`marks[i]` the
    /// colour of step i, `at` the current one).
    fn frame(
        &mut self,
        pictures: [&[u8]; 3],
        w: usize,
        h: usize,
        marks: &[[u8; 3]],
        at: usize,
    ) -> Result<()> {
        let width = 3 * w;
        let mut rgb = vec![235u8; width * (h + STRIP) * 3];
        for (p, pic) in pictures.iter().enumerate() {
            for y in 0..h {
                let from = &pic[y * w * 3..(y + 1) * w * 3];
                let to = (y * width + p * w) * 3;
                rgb[to..to + w * 3].copy_from_slice(from);
            }
        }
        let n = marks.len().max(1);
        for x in 0..width {
            let i = (x * n / width).min(n - 1);
            let colour = if i <= at {
                marks[i.min(marks.len().saturating_sub(1))]
            } else {
                [200, 200, 200]
            };
            for y in h + 2..h + STRIP - 2 {
                let k = (y * width + x) * 3;
                rgb[k..k + 3].copy_from_slice(&colour);
            }
        }
        let mut frame = gif::Frame::from_rgb_speed(width as u16, (h + STRIP) as u16, &rgb, 10);
        frame.delay = 25; // hundredths of a second
        self.encoder
            .write_frame(&frame)
            .with_context(|| format!("writing {}", self.path.display()))
    }
}

/// The plan entry that a line of high-level step `step` belongs to: the open one if it is that
/// step, else a new entry starting at low-level step `first`.
fn plan_entry(
    plan: &mut Vec<ViewPlanStep>,
    open: Option<usize>,
    step: &str,
    first: usize,
) -> usize {
    match open {
        Some(p) if plan[p].step == step => p,
        _ => {
            plan.push(ViewPlanStep {
                step: step.to_string(),
                failure: None,
                first,
                count: 0,
            });
            plan.len() - 1
        }
    }
}

/// The task's parameters, found among the objects at the start.
fn task_objects(trajectory: &envs::alfred::Trajectory, sim: &Simulator) -> Result<Vec<ViewObject>> {
    let mut objects = Vec::new();
    let Some(p) = &trajectory.pddl_params else {
        return Ok(objects);
    };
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
    Ok(objects)
}

/// The GIF strip's colour per step, known from the log before the replay.
fn strip_marks(lines: &[LogLine]) -> Vec<[u8; 3]> {
    lines
        .iter()
        .filter_map(|l| match l {
            LogLine::Step {
                action, failure, ..
            } => Some(if failure.is_some() {
                [200, 40, 40]
            } else if action.is_interaction() {
                [255, 176, 0]
            } else {
                [90, 90, 90]
            }),
            _ => None,
        })
        .chain([[40, 160, 40]])
        .collect()
}

/// Where an episode's pictures go while it is re-executed: every frame's RGB, depth and
/// instance PNGs (and the target's mask), the GIF, and the floor cells first seen at each step.
struct FrameWriter<'a> {
    dir: PathBuf,
    table: &'a planner::SemanticTable,
    animation: Option<Gif>,
    marks: Vec<[u8; 3]>,
    voxelizer: planner::Voxelizer,
    seen: BTreeMap<(i32, i32), usize>,
}

impl FrameWriter<'_> {
    /// Frame `k` of `sim`, and whether `object` shows in it (its mask is then written too).
    fn frame(
        &mut self,
        sim: &Simulator,
        k: usize,
        object: Option<&envs::ObjectId>,
    ) -> Result<bool> {
        let obs = sim.observe()?;
        let f = &obs.frame;
        let name = |kind: &str| self.dir.join(format!("{kind}_{k:04}.png"));
        let (depth, seg) = (
            crate::pictures::depth_rgb(f),
            crate::pictures::segmentation_rgb(&obs),
        );
        crate::pictures::write_rgb(&name("rgb"), f.width, f.height, &f.rgb)?;
        crate::pictures::write_rgb(&name("depth"), f.width, f.height, &depth)?;
        crate::pictures::write_rgb(&name("seg"), f.width, f.height, &seg)?;
        if let Some(a) = self.animation.as_mut() {
            a.frame([&f.rgb, &depth, &seg], f.width, f.height, &self.marks, k)?;
        }
        let points = planner::FramePoints::from_observation(&obs, self.table)?;
        for key in self.voxelizer.voxelize(&points).keys {
            self.seen.entry((key[0], key[2])).or_insert(k);
        }
        let Some(target) = object else {
            return Ok(false);
        };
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
        if !hit.iter().any(|&h| h) {
            return Ok(false);
        }
        crate::pictures::write_mask(&name("mask"), f.width, f.height, &hit)?;
        Ok(true)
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
    gif: bool,
) -> Result<EpisodeView> {
    let open = open_log(log)?;
    let Some(LogLine::Episode {
        task,
        repeat_idx,
        planner,
        goal_instruction,
        ..
    }) = open.lines.first()
    else {
        bail!("{}: the first line is not an episode header", log.display());
    };
    let id = super::episode_id(task, *repeat_idx);
    let frames = out.join("frames").join(&id);
    std::fs::create_dir_all(&frames).with_context(|| format!("creating {}", frames.display()))?;
    let gif_dir = out.join("gifs");
    if gif {
        std::fs::create_dir_all(&gif_dir)
            .with_context(|| format!("creating {}", gif_dir.display()))?;
    }
    let mut writer = FrameWriter {
        dir: frames,
        table,
        animation: None,
        marks: strip_marks(&open.lines),
        voxelizer: planner::Voxelizer::new(SEEN_VOXEL_M)?,
        seen: BTreeMap::new(),
    };
    let mut objects = Vec::new();
    let mut plan: Vec<ViewPlanStep> = Vec::new();
    let mut steps: Vec<ViewStep> = Vec::new();
    let mut open_step: Option<usize> = None;
    let done = reexecute(&open, layouts, constants, |sim, line| {
        match line {
            // The header comes first: the simulator is at the episode's start.
            LogLine::Episode { .. } => {
                objects = task_objects(&open.trajectory, sim)?;
                if gif {
                    let first = sim.observe()?;
                    writer.animation = Some(Gif::create(
                        gif_dir.join(format!("{id}.gif")),
                        first.frame.width,
                        first.frame.height,
                    )?);
                }
            }
            LogLine::Step {
                high_level_step,
                saw,
                pose,
                action,
                failure,
                ..
            } => {
                let p = plan_entry(&mut plan, open_step, high_level_step, steps.len());
                open_step = Some(p);
                let object = action.target();
                let mask = writer.frame(sim, steps.len(), object)?;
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
                let p = plan_entry(&mut plan, open_step, step, steps.len());
                plan[p].failure = failure.clone();
                open_step = None;
            }
            LogLine::Result { .. } => {}
        }
        Ok(())
    })?;
    writer.frame(&done.sim, steps.len(), None)?;
    let gif = writer.animation.is_some();
    drop(writer.animation.take()); // the encoder writes the GIF's trailer when dropped
    let grid = envs::geometry::GRID_M;
    let view = EpisodeView {
        id: id.clone(),
        task: task.clone(),
        repeat_idx: *repeat_idx,
        planner: planner.clone(),
        goal: goal_instruction.clone(),
        result: open.result.clone(),
        plan,
        steps,
        cells: done
            .sim
            .navigable_cells()
            .iter()
            .map(|c| (f64::from(c.0) * grid, f64::from(c.1) * grid))
            .collect(),
        grid_m: grid,
        objects,
        seen: writer
            .seen
            .into_iter()
            .map(|((x, z), k)| (x, z, k))
            .collect(),
        seen_voxel_m: SEEN_VOXEL_M,
        mismatches: done.mismatches,
        gif,
    };
    save_view(out, &view)?;
    Ok(view)
}

/// `out/episodes/ID.js`: the episode's data for the viewer's page.
fn save_view(out: &Path, view: &EpisodeView) -> Result<()> {
    let episodes = out.join("episodes");
    std::fs::create_dir_all(&episodes)
        .with_context(|| format!("creating {}", episodes.display()))?;
    let id = &view.id;
    crate::files::write_atomic(
        &episodes.join(format!("{id}.js")),
        super::data_script(&format!("episode:{id}"), view)?.as_bytes(),
    )
}
