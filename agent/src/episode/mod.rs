//! One ALFRED episode under the Scene-LLM loop (the paper's two-step inference): per
//! high-level step, the egocentric query turns the current frame into "I saw …", the scene
//! memory has taken every frame through F(t+1) = F(t)·(1 − V̂) + F̂·V̂, the planning query
//! gives "Next-step:", and the controller executes it. A failed step is re-planned.

//!
//! - [`result`]: what an episode leaves (its records, results, why it ended).
//! - [`search`]: the search for a step's object elsewhere.

mod result;
mod search;

use std::collections::BTreeSet;
use std::time::Instant;

use anyhow::Result;
use envs::alfred::{ground_truth_plan, Constants, Episode, Goal, GoalProgress, Limits, PlanStep};
use envs::Env;
use planner::supports::Supports;
use serde::{Deserialize, Serialize};

use crate::controller::{Body, StepFailure};
use crate::planning::{parse_step, Query, SceneLlm, SceneTracker};
pub use result::{Ended, EpisodeResult, HighLevelRecord};
use search::{other_place, Reached, Search};

/// Which high-level planner drives the loop.
pub enum Planner<'m> {
    /// The Scene-LLM checkpoint.
    SceneLlm(&'m SceneLlm),
    /// The ground-truth plan, step by step: the controller's upper bound.
    Oracle,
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

/// At most this many high-level steps (planned or failed) per episode.
const MAX_HIGH_LEVEL_STEPS: usize = 40;
/// A step that failed this many times in a row ends the episode.
const MAX_REPEATED_FAILURES: usize = 3;
/// Such re-plans in one episode: a search that finds nothing should not spend the step budget.
const MAX_REPLANS: usize = 5;

/// What a demo adds to an episode: its own instruction, and a look at every step.
#[derive(Default)]
pub struct Hooks<'h> {
    /// Replaces the annotation's goal instruction (the goal conditions stay the task's).
    pub goal: Option<String>,
    /// Called after each high-level step with the goal conditions met so far.
    #[allow(clippy::type_complexity)]
    pub on_step: Option<Box<dyn FnMut(&HighLevelRecord, GoalProgress) + 'h>>,
}

/// The egocentric query on the current frame (empty for the oracle, which needs none).
fn describe(
    planner: &Planner<'_>,
    tracker: &mut Option<SceneTracker>,
    obs: &envs::Observation,
) -> Result<String> {
    match (planner, tracker) {
        (Planner::SceneLlm(m), Some(t)) => Ok(m.describe(&t.tokens.frame_features(obs)?)?),
        _ => Ok(String::new()),
    }
}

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

/// What the loop keeps of the start: the first frame's "I saw", and the look-around's scene
/// tokens, classes and supports (the ablations read these instead of the updated ones).
struct Start {
    saw: String,
    scene: Option<Vec<f32>>,
    seen: BTreeSet<String>,
    supports: Supports,
}

/// Where the episode stands between high-level steps.
#[derive(Default)]
struct Progress {
    done: Vec<PlanStep>,
    /// What the planner reads as completed: `done`, less a Navigation that led where the next
    /// step's object was not (and the steps after it), so the plan reads as if it had gone to
    /// the new place at once, as every training plan does.
    context: Vec<PlanStep>,
    search: Option<Search>,
    replans: usize,
    repeated: usize,
    last_failed: Option<String>,
}

/// [`run_episode`] with hooks.
pub fn run_episode_with<E: Env + ?Sized>(
    env: &mut E,
    episode: &Episode,
    constants: &Constants,
    planner: &Planner<'_>,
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
    let truth_steps: Vec<PlanStep> = truth.steps().cloned().collect();
    env.reset(episode)?;
    let tracker = match planner {
        Planner::SceneLlm(m) => Some(SceneTracker::new(
            m.tokenizer_3d()?,
            m.support_classes().clone(),
        )?),
        Planner::Oracle => None,
    };
    let mut body = Body::new(env, tracker, options.limits)?;
    let start = start(planner, &mut body)?;
    let mut at = Progress::default();
    let mut log: Vec<HighLevelRecord> = Vec::new();
    // What ended the episode: the planner's Stop, a budget, a failing step, or else this.
    let mut ended = Ended::StepCap(MAX_HIGH_LEVEL_STEPS);
    for _ in 0..MAX_HIGH_LEVEL_STEPS {
        if body.exhausted() {
            ended = Ended::OutOfBudget;
            break;
        }
        let saw = if options.egocentric_update {
            describe(planner, &mut body.sink, &body.obs)?
        } else {
            start.saw.clone()
        };
        let step = match planner {
            Planner::Oracle => truth_steps.get(at.done.len()).cloned(),
            Planner::SceneLlm(m) => {
                let ask = Ask {
                    model: m,
                    options,
                    start: &start,
                    saw: &saw,
                    goal: &goal_text,
                    constants,
                };
                ask.next_step(&body.sink, &at)?
            }
        };
        let Some(step) = step else {
            ended = Ended::Stop;
            break;
        };
        let first_action = body.log.len();
        let outcome = body.execute(&step)?;
        log.push(HighLevelRecord {
            step: step.to_string(),
            saw,
            failure: outcome.as_ref().err().map(ToString::to_string),
            actions: body.log[first_action..].to_vec(),
        });
        if let (Some(f), Some(last)) = (hooks.on_step.as_mut(), log.last()) {
            f(last, goal.progress(&body.env().world_state()?));
        }
        if let Some(stop) = at.after(planner, &body.sink, step, outcome) {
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

/// The body at the start: the Scene-LLM loop looks around first (the scene tokens the model
/// was trained on come from this look-around), and keeps what the start showed.
fn start<E: Env + ?Sized>(
    planner: &Planner<'_>,
    body: &mut Body<'_, E, Option<SceneTracker>>,
) -> Result<Start> {
    if let Planner::SceneLlm(_) = planner {
        body.look_around()?;
    }
    let saw = describe(planner, &mut body.sink, &body.obs)?;
    let tracker = body.sink.as_ref();
    Ok(Start {
        saw,
        scene: tracker.map(SceneTracker::scene_features),
        seen: tracker.map(|t| t.seen.clone()).unwrap_or_default(),
        supports: tracker.map(|t| t.supports.clone()).unwrap_or_default(),
    })
}

/// One planning question to the model at a high-level step.
struct Ask<'a> {
    model: &'a SceneLlm,
    options: &'a LoopOptions,
    start: &'a Start,
    saw: &'a str,
    goal: &'a str,
    constants: &'a Constants,
}

impl Ask<'_> {
    /// The model's next step: another place while a search asks for one, a choice between
    /// the searched step and the place's opening at the place reached, else its next step.
    /// `None` for Stop.
    fn next_step(&self, tracker: &Option<SceneTracker>, at: &Progress) -> Result<Option<PlanStep>> {
        let (scene, seen, supports) = match (tracker, self.options.scene_update) {
            (Some(t), true) => (t.scene_features(), &t.seen, &t.supports),
            _ => (
                self.start.scene.clone().unwrap_or_default(),
                &self.start.seen,
                &self.start.supports,
            ),
        };
        let names: Vec<String> = at.context.iter().map(ToString::to_string).collect();
        let retry = at
            .search
            .as_ref()
            .and_then(|s| s.retry_options(&self.constants.openable_class_list));
        let query = Query {
            scene: &scene,
            seen,
            supports: self.options.seen_places.then_some(supports),
            description: self.saw,
            goal: self.goal,
            done: &names,
        };
        let m = self.model;
        let text = match (at.search.as_ref().filter(|s| s.asking), retry) {
            (Some(s), _) => m.next_navigation(&query, &s.tried, s.hidden)?,
            (None, Some(options)) => Some(m.choose_among(&query, &options)?),
            (None, None) => Some(m.next_step(&query)?),
        };
        Ok(match text {
            Some(t) if t != "Stop" => parse_step(&t),
            _ => None,
        })
    }
}

impl Progress {
    /// Takes a step's outcome: the search's bookkeeping, the step done (or passed over, or
    /// its place re-planned), the run of failures. `Some` when the episode ends here.
    fn after(
        &mut self,
        planner: &Planner<'_>,
        tracker: &Option<SceneTracker>,
        step: PlanStep,
        outcome: Result<(), StepFailure>,
    ) -> Option<Ended> {
        if let Some(s) = self.search.as_mut() {
            if outcome.is_ok() {
                if s.asking {
                    s.reached = Some(Reached {
                        place: step.object.clone(),
                        opened: false,
                    });
                } else if let Some(r) = s.reached.as_mut() {
                    r.opened |= step.action == "OpenObject";
                }
            }
            s.asking = false;
        }
        match outcome {
            Ok(()) => {
                if let Some(s) = self.search.take_if(|s| s.step == step.to_string()) {
                    s.found(&mut self.context);
                }
                self.completed(step);
            }
            Err(StepFailure::OutOfBudget) => return Some(Ended::OutOfBudget),
            // A Navigation target never found is passed over: the next interaction searches
            // for its own object (a stove burner hidden under the pan to pick up, say).
            Err(StepFailure::NotFound(_)) if step.action == "Navigation" => self.completed(step),
            // The object is not where the plan went (a tomato looked for on the counter, in
            // the fridge): re-plan the place, the model naming the next likeliest one.
            Err(StepFailure::Unseen(class))
                if self.replans < MAX_REPLANS
                    && self.search_elsewhere(planner, tracker, &step, &class) =>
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

    fn completed(&mut self, step: PlanStep) {
        self.done.push(step.clone());
        self.context.push(step);
        self.repeated = 0;
        self.last_failed = None;
    }

    /// Whether the model may look for `step`'s unseen `class` elsewhere ([`other_place`]):
    /// only Scene-LLM re-plans a place.
    fn search_elsewhere(
        &mut self,
        planner: &Planner<'_>,
        tracker: &Option<SceneTracker>,
        step: &PlanStep,
        class: &str,
    ) -> bool {
        let Planner::SceneLlm(m) = planner else {
            return false;
        };
        let finds = !m.is_place(class);
        let shown = tracker
            .as_ref()
            .is_some_and(|t| t.seen.iter().any(|c| c.eq_ignore_ascii_case(class)));
        other_place(
            &mut self.context,
            &mut self.search,
            step,
            finds,
            finds && !shown,
        )
    }
}
