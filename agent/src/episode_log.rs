//! Episode logs: every low-level step (pose, action, result, the high-level step it served,
//! the "I saw" text the planner read) as JSON lines, and their re-execution: `scene-llm replay
//! --log` runs the logged actions in a fresh simulator and checks the same outcome.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use envs::alfred::{read_records, Constants, Goal, GoalProgress, Layouts};
use envs::{Action, ActionFailure, Env, Pose, Simulator};
use serde::{Deserialize, Serialize};

use crate::episode::{EpisodeResult, HighLevelRecord};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum LogLine {
    Episode {
        data: String,
        task: String,
        repeat_idx: usize,
        planner: String,
        goal_instruction: String,
    },
    Step {
        index: usize,
        high_level_step: String,
        saw: String,
        pose: Pose,
        action: Action,
        failure: Option<ActionFailure>,
    },
    HighLevel {
        step: String,
        failure: Option<String>,
    },
    Result {
        result: EpisodeResult,
    },
}

/// Where `eval --logs DIR` puts an episode's log.
pub fn log_path(dir: &Path, task: &str, repeat_idx: usize) -> PathBuf {
    dir.join(log_name(task, repeat_idx))
}

/// `look_at…-323/trial_T2019…` annotation 0 → `look_at…-323%2Ftrial_T2019….0.jsonl`: letters,
/// digits, `_`, `-` and `.` stay, every other byte is `%XX`, so no two episodes share a name
/// and no shell needs it quoted.
pub fn log_name(task: &str, repeat_idx: usize) -> String {
    let mut name = String::new();
    for b in task.bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.') {
            name.push(b as char);
        } else {
            name.push_str(&format!("%{b:02X}"));
        }
    }
    format!("{name}.{repeat_idx}.jsonl")
}

pub fn write_log(
    path: &Path,
    data: &Path,
    planner: &str,
    records: &[HighLevelRecord],
    result: &EpisodeResult,
) -> Result<()> {
    let mut lines = vec![LogLine::Episode {
        data: data.display().to_string(),
        task: result.task.clone(),
        repeat_idx: result.repeat_idx,
        planner: planner.to_string(),
        goal_instruction: result.goal_instruction.clone(),
    }];
    let mut index = 0;
    for r in records {
        for a in &r.actions {
            lines.push(LogLine::Step {
                index,
                high_level_step: r.step.clone(),
                saw: r.saw.clone(),
                pose: a.pose_before,
                action: a.action.clone(),
                failure: a.failure.clone(),
            });
            index += 1;
        }
        lines.push(LogLine::HighLevel {
            step: r.step.clone(),
            failure: r.failure.clone(),
        });
    }
    lines.push(LogLine::Result {
        result: result.clone(),
    });
    // Write whole, then rename: a log is either complete or absent.
    let mut text = String::new();
    for l in &lines {
        text.push_str(&serde_json::to_string(l)?);
        text.push('\n');
    }
    crate::files::write_atomic(path, text.as_bytes())
}

/// Longest line an episode log may hold (a step with its "I saw" is a few kB).
pub const MAX_LINE_BYTES: usize = 1 << 20;

pub fn read_log(path: &Path) -> Result<Vec<LogLine>> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut reader = std::io::BufReader::new(file);
    let mut out = Vec::new();
    while let Some(line) = envs::files::read_line_bounded(&mut reader, MAX_LINE_BYTES)
        .with_context(|| format!("{}: line {}", path.display(), out.len() + 1))?
    {
        let text = String::from_utf8_lossy(&line);
        if text.trim().is_empty() {
            continue;
        }
        out.push(serde_json::from_str(&text).with_context(|| {
            format!(
                "{}: line {} is not a log line",
                path.display(),
                out.len() + 1
            )
        })?);
    }
    Ok(out)
}

/// What re-executing a log found.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogReplay {
    pub task: String,
    /// The logged actions re-executed.
    pub steps: usize,
    /// The result's `path_len_agent`: also the look-around turns (four right turns, back to
    /// the same pose), which the log leaves out.
    #[serde(default)]
    pub path_len_agent: usize,
    /// Steps whose pose or result differed from the log (first few).
    pub mismatches: Vec<String>,
    pub progress: GoalProgress,
    pub logged: GoalProgress,
}

impl LogReplay {
    pub fn same_outcome(&self) -> bool {
        self.mismatches.is_empty() && self.progress == self.logged
    }
}

/// A complete log and the trajectory it was run on.
pub struct OpenLog {
    pub lines: Vec<LogLine>,
    pub trajectory: envs::alfred::Trajectory,
    /// Its result line's.
    pub result: EpisodeResult,
}

/// Reads a log whose first line is its episode header and last its result, and finds its
/// trajectory in the data file the header names.
pub fn open_log(path: &Path) -> Result<OpenLog> {
    let lines = read_log(path)?;
    let Some(LogLine::Episode { data, task, .. }) = lines.first() else {
        bail!(
            "{}: the first line is not an episode header",
            path.display()
        );
    };
    let Some(LogLine::Result { result }) = lines.last() else {
        bail!("{}: no result line; the log is incomplete", path.display());
    };
    let result = result.clone();
    let records = read_records(Path::new(data))
        .with_context(|| format!("{}: reading its data file {data}", path.display()))?;
    let trajectory = records
        .iter()
        .map(|r| r.parse())
        .find(|t| t.as_ref().is_ok_and(|t| &t.task == task))
        .with_context(|| format!("{}: task {task} is not in {data}", path.display()))??;
    Ok(OpenLog {
        lines,
        trajectory,
        result,
    })
}

/// What re-executing a log found: the simulator after its last action, how many actions it
/// took, and where the simulator disagreed with the log (the first ten).
pub struct Reexecuted {
    pub sim: Simulator,
    pub steps: usize,
    pub mismatches: Vec<String>,
}

/// Re-executes a log's actions on a fresh simulator, checking each logged pose and outcome
/// against what the simulator does now. `visit` sees every line first, a step's with the
/// simulator as it is before the step's action. `replay --log` and the viewer both read logs
/// through this one loop.
pub fn reexecute(
    log: &OpenLog,
    layouts: std::sync::Arc<Layouts>,
    constants: std::sync::Arc<Constants>,
    mut visit: impl FnMut(&Simulator, &LogLine) -> Result<()>,
) -> Result<Reexecuted> {
    let mut sim = Simulator::new(layouts, constants);
    sim.reset_trajectory(&log.trajectory)?;
    let mut mismatches = Vec::new();
    let mut steps = 0;
    for line in &log.lines {
        visit(&sim, line)?;
        let LogLine::Step {
            index,
            pose,
            action,
            failure,
            ..
        } = line
        else {
            continue;
        };
        let now = sim.agent_pose().context("the simulator lost its agent")?;
        if now != *pose && mismatches.len() < 10 {
            mismatches.push(format!("step {index}: pose {now:?}, the log has {pose:?}"));
        }
        let outcome = sim.step(action)?;
        if outcome.failure != *failure && mismatches.len() < 10 {
            mismatches.push(format!(
                "step {index} {action}: {:?}, the log has {failure:?}",
                outcome.failure
            ));
        }
        steps += 1;
    }
    Ok(Reexecuted {
        sim,
        steps,
        mismatches,
    })
}

/// Re-execute `path` on a fresh simulator; with `frames`, write every frame's RGB and a
/// top-down map of the path there.
pub fn replay_log(
    path: &Path,
    layouts: std::sync::Arc<Layouts>,
    constants: std::sync::Arc<Constants>,
    frames: Option<&Path>,
) -> Result<LogReplay> {
    let log = open_log(path)?;
    if let Some(dir) = frames {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let write_frame = |sim: &Simulator, i: usize| -> Result<()> {
        if let Some(dir) = frames {
            let obs = sim.observe()?;
            let f = &obs.frame;
            crate::pictures::write_rgb(
                &dir.join(format!("frame_{i:04}.png")),
                f.width,
                f.height,
                &f.rgb,
            )?;
        }
        Ok(())
    };
    let mut cells = Vec::new();
    let done = reexecute(&log, layouts, constants, |sim, line| {
        if let LogLine::Step { .. } = line {
            write_frame(sim, cells.len())?;
            cells.push(
                sim.agent_pose()
                    .context("the simulator lost its agent")?
                    .cell,
            );
        }
        Ok(())
    })?;
    let sim = &done.sim;
    write_frame(sim, done.steps)?;
    if let Some(p) = sim.agent_pose() {
        cells.push(p.cell);
    }
    if let Some(dir) = frames {
        let (w, h, rgb) = crate::pictures::trajectory_map(&sim.navigable_cells(), &cells);
        crate::pictures::write_rgb(&dir.join("map.png"), w, h, &rgb)?;
    }
    let progress = Goal::from_trajectory(&log.trajectory)?.progress(&sim.world_state()?);
    Ok(LogReplay {
        task: log.trajectory.task.clone(),
        steps: done.steps,
        path_len_agent: log.result.path_len_agent,
        mismatches: done.mismatches,
        progress,
        logged: GoalProgress {
            met: log.result.goal_conditions_met,
            total: log.result.goal_conditions_total,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_names_are_distinct_and_need_no_quoting() {
        assert_eq!(
            log_name("pick-Mug-323/trial_T1", 2),
            "pick-Mug-323%2Ftrial_T1.2.jsonl"
        );
        // `a/b` and `a__b` once shared a name.
        assert_ne!(log_name("a/b", 0), log_name("a__b", 0));
        assert_ne!(log_name("a%2Fb", 0), log_name("a/b", 0));
        assert_ne!(log_name("a.1", 0), log_name("a", 10));
        assert!(log_name("x y#z", 0)
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"_-.%".contains(&b)));
    }
}
