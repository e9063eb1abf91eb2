//! One ALFRED episode under the Scene-LLM loop (the paper's two-step inference): per
//! high-level step, the egocentric query turns the current frame into "I saw …", the scene
//! memory has taken every frame through F(t+1) = F(t)·(1 − V̂) + F̂·V̂, the planning query
//! gives "Next-step:", and the controller executes it. A failed step is re-planned.
//!
//! The loop drives any [`LoopPlanner`]:
//! - [`scene_llm`]: Scene-LLM, which owns its scene memory and its search for an unseen object.
//! - [`oracle`]: the ground-truth plan, the controller's upper bound.
//! - [`search`]: that search (another place for a step's object, then the step there).
//! - [`result`]: what an episode leaves (its records, results, why it ended).

mod oracle;
mod result;
mod scene_llm;
mod search;

use std::ops::ControlFlow;
use std::time::Instant;

use anyhow::Result;
use envs::alfred::{
    ground_truth_plan, Constants, Episode, Goal, GoalProgress, Limits, PlanStep, StepAction,
};
use envs::{Env, Observation};
use serde::{Deserialize, Serialize};

use crate::controller::map::KnownMap;
use crate::controller::{Body, FrameSink, LowLevelRecord, StepFailure};
use crate::planning::SceneLlm;
pub use oracle::OracleLoop;
pub use result::{Ended, EpisodeResult, HighLevelRecord};
pub use scene_llm::SceneLlmLoop;

/// Which high-level planner drives the loop.
pub enum Planner<'m> {
    /// The Scene-LLM checkpoint.
    SceneLlm(&'m SceneLlm),
    /// The ground-truth plan, step by step: the controller's upper bound.
    Oracle,
}

/// A high-level planner of the loop. It watches every frame the body sees (its `FrameSink`),
/// describes the current one, names the next step, and hears how each step went.
pub trait LoopPlanner: FrameSink {
    /// Whether the body looks around before the first step.
    fn looks_around(&self) -> bool {
        false
    }
    /// Once, with the body at the start (after the look-around).
    fn start(&mut self, _obs: &Observation) -> Result<()> {
        Ok(())
    }
    /// The "I saw" the next query reads (empty: the planner reads none).
    fn describe(&mut self, _obs: &Observation) -> Result<String> {
        Ok(String::new())
    }
    /// The next step after `done` (every step completed or passed over), having read `saw`;
    /// `None` for Stop.
    fn next_step(&mut self, saw: &str, done: &[PlanStep]) -> Result<Option<PlanStep>>;
    /// What became of `step` (`ok`: it completed), before the loop counts it.
    fn outcome(&mut self, _step: &PlanStep, _ok: bool) {}
    /// `step` counts as done (completed, or a Navigation passed over).
    fn completed(&mut self, _step: &PlanStep) {}
    /// Whether to look for `step`'s `class`, which never came into view where the plan led,
    /// elsewhere: the next step asked is then another place.
    fn look_elsewhere(&mut self, _step: &PlanStep, _class: &str) -> bool {
        false
    }
    /// The scene memory the planner reads, for pictures (none: it keeps none).
    fn memory(&self) -> Option<&planner::SceneMemory> {
        None
    }
}

/// The paper's ablation switches.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct LoopOptions {
    /// Re-describe the current frame at every step (off: the start frame's description).
    pub egocentric_update: bool,
    /// Feed the updated scene memory at every step (off: the start look-around's tokens).
    pub scene_update: bool,
    /// Decode only steps that keep to the goal parser's reading (`planner::goal_steps`).
    /// Results files from before it existed were decoded without it.
    #[serde(default)]
    pub goal_constraint: bool,
    /// Send a Navigation the model follows with a pickup where the frames have shown such an
    /// object resting (`planning::place_for_pickup`). Results files from before: without.
    #[serde(default)]
    pub seen_places: bool,
    pub limits: Limits,
}

impl Default for LoopOptions {
    fn default() -> Self {
        LoopOptions {
            egocentric_update: true,
            scene_update: true,
            goal_constraint: true,
            seen_places: true,
            limits: Limits::default(),
        }
    }
}

/// What a demo adds to an episode: its own instruction, a look at every step, and a say in
/// whether the next one runs.
#[derive(Default)]
#[allow(clippy::type_complexity)]
pub struct Hooks<'h> {
    /// Replaces the annotation's goal instruction (the goal conditions stay the task's).
    pub goal: Option<String>,
    /// Called before each high-level step (it may wait there: a paused demo); `Break` ends
    /// the episode as [`Ended::Stopped`].
    pub gate: Option<Box<dyn FnMut() -> ControlFlow<()> + 'h>>,
    /// Called once a step is chosen, before the body executes it: its "I saw" and the step.
    pub on_plan: Option<Box<dyn FnMut(&str, &PlanStep) + 'h>>,
    /// Called after each high-level step.
    pub on_step: Option<Box<dyn FnMut(&StepView<'_>) + 'h>>,
}

/// What a hook sees after a high-level step.
pub struct StepView<'a> {
    pub record: &'a HighLevelRecord,
    /// The goal conditions met so far.
    pub progress: GoalProgress,
    /// The body's view now.
    pub obs: &'a Observation,
    /// The controller's map of what it has observed.
    pub map: &'a KnownMap,
    /// Every low-level action so far (each with the pose it started from).
    pub actions: &'a [LowLevelRecord],
    /// The planner's scene memory, if it keeps one.
    pub memory: Option<&'a planner::SceneMemory>,
}

/// At most this many high-level steps (planned or failed) per episode.
const MAX_HIGH_LEVEL_STEPS: usize = 40;
/// A step that failed this many times in a row ends the episode.
const MAX_REPEATED_FAILURES: usize = 3;
/// Such re-plans in one episode: a search that finds nothing should not spend the step budget.
const MAX_REPLANS: usize = 5;

/// Run one episode on `env`; returns the result and the step log.
pub fn run_episode<E: Env + ?Sized>(
    env: &mut E,
    episode: &Episode,
    constants: &Constants,
    planner: &Planner<'_>,
    options: &LoopOptions,
) -> Result<(EpisodeResult, Vec<HighLevelRecord>)> {
    run_episode_with(env, episode, constants, planner, options, Hooks::default())
}

/// [`run_episode`] with hooks.
pub fn run_episode_with<E: Env + ?Sized>(
    env: &mut E,
    episode: &Episode,
    constants: &Constants,
    planner: &Planner<'_>,
    options: &LoopOptions,
    hooks: Hooks<'_>,
) -> Result<(EpisodeResult, Vec<HighLevelRecord>)> {
    let goal = hooks
        .goal
        .clone()
        .unwrap_or_else(|| episode.goal_instruction().to_string());
    match planner {
        Planner::SceneLlm(m) => {
            let mut p = SceneLlmLoop::new(m, *options, constants, goal)?;
            drive(env, episode, constants, &mut p, options, hooks)
        }
        Planner::Oracle => {
            let truth = ground_truth_plan(&episode.trajectory, constants)?;
            let mut p = OracleLoop::new(&truth);
            drive(env, episode, constants, &mut p, options, hooks)
        }
    }
}

/// Where the episode stands between high-level steps.
#[derive(Default)]
struct Progress {
    /// Every step completed or passed over.
    done: Vec<PlanStep>,
    replans: usize,
    repeated: usize,
    last_failed: Option<String>,
}

/// The loop itself, with any planner.
pub fn drive<E: Env + ?Sized, P: LoopPlanner>(
    env: &mut E,
    episode: &Episode,
    constants: &Constants,
    planner: &mut P,
    options: &LoopOptions,
    mut hooks: Hooks<'_>,
) -> Result<(EpisodeResult, Vec<HighLevelRecord>)> {
    let started = Instant::now();
    let t = &episode.trajectory;
    let goal_text = hooks
        .goal
        .clone()
        .unwrap_or_else(|| episode.goal_instruction().to_string());
    let goal = Goal::from_trajectory(t)?;
    let truth = ground_truth_plan(t, constants)?;
    env.reset(episode)?;
    let mut body = Body::new(env, planner, options.limits)?;
    if body.sink.looks_around() {
        body.look_around()?;
    }
    body.sink.start(&body.obs)?;
    let mut at = Progress::default();
    let mut log: Vec<HighLevelRecord> = Vec::new();
    // What ended the episode: the planner's Stop, a budget, a failing step, or else this.
    let mut ended = Ended::StepCap(MAX_HIGH_LEVEL_STEPS);
    for _ in 0..MAX_HIGH_LEVEL_STEPS {
        if body.exhausted() {
            ended = Ended::OutOfBudget;
            break;
        }
        if let Some(gate) = hooks.gate.as_mut() {
            if gate().is_break() {
                ended = Ended::Stopped;
                break;
            }
        }
        let saw = body.sink.describe(&body.obs)?;
        let Some(step) = body.sink.next_step(&saw, &at.done)? else {
            ended = Ended::Stop;
            break;
        };
        if let Some(f) = hooks.on_plan.as_mut() {
            f(&saw, &step);
        }
        let first_action = body.log.len();
        let outcome = body.execute(&step)?;
        log.push(HighLevelRecord {
            step: step.to_string(),
            saw,
            failure: outcome.as_ref().err().map(ToString::to_string),
            actions: body.log[first_action..].to_vec(),
        });
        if let (Some(f), Some(last)) = (hooks.on_step.as_mut(), log.last()) {
            f(&StepView {
                record: last,
                progress: goal.progress(&body.env().world_state()?),
                obs: &body.obs,
                map: &body.map,
                actions: &body.log,
                memory: body.sink.memory(),
            });
        }
        if let Some(stop) = at.after(&mut *body.sink, step, outcome) {
            ended = stop;
            break;
        }
    }
    let progress = goal.progress(&body.env().world_state()?);
    let result = EpisodeResult::of_run(
        episode,
        goal_text,
        &truth,
        &at.done,
        at.last_failed.as_deref(),
        progress,
        &body.budget,
        ended,
    )?;
    Ok((
        EpisodeResult {
            seconds: started.elapsed().as_secs_f64(),
            ..result
        },
        log,
    ))
}

impl Progress {
    /// Takes a step's outcome: the planner hears it, the step is done (or passed over, or its
    /// place re-planned), failures in a row are counted. `Some` when the episode ends here.
    fn after(
        &mut self,
        planner: &mut impl LoopPlanner,
        step: PlanStep,
        outcome: Result<(), StepFailure>,
    ) -> Option<Ended> {
        planner.outcome(&step, outcome.is_ok());
        match outcome {
            Ok(()) => self.completed(planner, step),
            Err(StepFailure::OutOfBudget) => return Some(Ended::OutOfBudget),
            // A Navigation target never found is passed over: the next interaction searches
            // for its own object (a stove burner hidden under the pan to pick up, say).
            Err(StepFailure::NotFound(_)) if step.is(StepAction::Navigation) => {
                self.completed(planner, step)
            }
            // The object is not where the plan went (a tomato looked for on the counter, in
            // the fridge): the planner may re-plan the place.
            Err(StepFailure::Unseen(class))
                if self.replans < MAX_REPLANS && planner.look_elsewhere(&step, &class) =>
            {
                self.last_failed = Some(step.to_string());
                self.repeated = 0;
                self.replans += 1;
            }
            Err(e) => {
                let name = step.to_string();
                self.repeated = if self.last_failed.as_deref() == Some(name.as_str()) {
                    self.repeated + 1
                } else {
                    1
                };
                self.last_failed = Some(name);
                if self.repeated >= MAX_REPEATED_FAILURES {
                    return Some(Ended::Failed {
                        step: step.to_string(),
                        times: self.repeated,
                        why: e.to_string(),
                    });
                }
            }
        }
        None
    }

    fn completed(&mut self, planner: &mut impl LoopPlanner, step: PlanStep) {
        planner.completed(&step);
        self.done.push(step);
        self.repeated = 0;
        self.last_failed = None;
    }
}
