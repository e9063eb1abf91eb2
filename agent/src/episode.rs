//! One ALFRED episode under the Scene-LLM loop (the paper's two-step inference): per
//! high-level step, the egocentric query turns the current frame into "I saw …", the scene
//! memory has taken every frame through F(t+1) = F(t)·(1 − V̂) + F̂·V̂, the planning query
//! gives "Next-step:", and the controller executes it. A failed step is re-planned.

use std::time::Instant;

use anyhow::Result;
use envs::alfred::{
    ground_truth_plan, Constants, Episode, EpisodeScore, Goal, GoalProgress, Limits, PlanStep,
};
use envs::Env;
use serde::{Deserialize, Serialize};

use crate::controller::{Body, LowLevelRecord, StepFailure};
use crate::planning::{parse_step, ModelPlanner, SceneTracker};

/// Which high-level planner drives the loop.
pub enum Planner<'m> {
    /// The Scene-LLM checkpoint.
    SceneLlm(&'m ModelPlanner),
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
/// Other places the planner may name for one step whose object never came into view.
const MAX_OTHER_PLACES: usize = 3;
/// Such re-plans in one episode: a search that finds nothing should not spend the step budget.
const MAX_REPLANS: usize = 5;

/// A search for a step's object elsewhere: the step that found nothing, the Navigations tried
/// for it, whether the next step asked for is the next place, and the place reached. Where
/// what never came into view is a thing to handle, not a place (a pan to put the ladle in, a
/// potato to slice), the step at the reached place is that step again, after opening the
/// place if the model opens it: the model, free, takes whatever it sees there instead (a pot
/// for the pan). Where it is a place (a cabinet to open, a lamp), another place may do.
struct Search {
    step: String,
    tried: Vec<String>,
    asking: bool,
    finds: bool,
    /// No frame has shown what it finds: it is likelier inside something closed.
    hidden: bool,
    reached: Option<Reached>,
}

/// The place a search walked to, and whether it was opened since.
struct Reached {
    place: String,
    opened: bool,
}

impl Search {
    /// The search's step succeeded at the reached place. Where the plan first walked to the
    /// thing itself ("Navigation pot" for a pot in the fridge), the context reads the walk to
    /// the place as that walk, the way ALFRED's plans write it ("Navigation pot, OpenObject
    /// fridge, PutObject dishsponge pot, PickupObject pot"), so the model goes on as they do
    /// (read as "Navigation fridge", it closes the fridge next, the pot left inside).
    fn found(self, context: &mut [PlanStep]) {
        let (Some(r), Some(first)) = (
            self.reached.as_ref(),
            self.tried
                .first()
                .and_then(|t| crate::planning::parse_step(t)),
        ) else {
            return;
        };
        if !self.finds
            || !self
                .step
                .split_whitespace()
                .skip(1)
                .any(|w| w == first.object)
        {
            return;
        }
        if let Some(walk) = context
            .iter_mut()
            .rev()
            .find(|s| s.action == "Navigation" && s.object == r.place)
        {
            *walk = first;
        }
    }

    /// The steps the model may choose between at a reached place: the step the search is for,
    /// and before it the place's opening where it opens.
    fn retry_options(&self, openable: &[String]) -> Option<Vec<String>> {
        let r = self.reached.as_ref().filter(|_| self.finds)?;
        let mut options = Vec::new();
        if !r.opened && openable.iter().any(|o| o.eq_ignore_ascii_case(&r.place)) {
            options.push(format!("OpenObject {}", r.place));
        }
        options.push(self.step.clone());
        Some(options)
    }
}

/// One high-level step as the log records it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HighLevelRecord {
    pub step: String,
    /// "I saw" text the planning query read.
    pub saw: String,
    /// `None` when the step completed.
    pub failure: Option<String>,
    /// Low-level actions it took.
    pub actions: Vec<LowLevelRecord>,
}

/// ALFRED's per-episode results, and what the agent did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    pub task: String,
    pub repeat_idx: usize,
    pub task_type: String,
    pub goal_instruction: String,
    pub success: bool,
    pub goal_conditions_met: usize,
    pub goal_conditions_total: usize,
    pub path_len_agent: usize,
    pub path_len_expert: usize,
    pub fails: usize,
    pub executed_plan: String,
    pub ground_truth_plan: String,
    /// Dynamic HLP, low end: the executed plan equals the ground truth.
    pub plan_match: bool,
    /// Dynamic HLP, high end: the completed steps are the ground truth or a prefix of it.
    #[serde(default)]
    pub plan_prefix_match: bool,
    /// The plan the agent pursued (its completed steps, and the step it ended on when that
    /// failed) names the task's object, destination, movable receptacle and lamp.
    #[serde(default)]
    pub parameters_match: bool,
    pub ended_because: String,
    pub seconds: f64,
}

impl EpisodeResult {
    /// An episode the backend could not run (a broken scene, a dead server): a failure with
    /// its reason and the goal conditions it would have had, so the metrics still count it.
    /// Whether the episode ended in an error of the run (its scene, its simulator), not by
    /// the agent: `--resume` runs it again.
    pub fn is_error(&self) -> bool {
        self.ended_because.starts_with("error: ")
    }

    pub fn errored(episode: &Episode, constants: &Constants, reason: String) -> EpisodeResult {
        let t = &episode.trajectory;
        let total = Goal::from_trajectory(t).map_or(0, |g| g.total());
        EpisodeResult {
            task: t.task.clone(),
            repeat_idx: episode.repeat_idx,
            task_type: t.task_type.clone().unwrap_or_default(),
            goal_instruction: episode.goal_instruction().to_string(),
            success: false,
            goal_conditions_met: 0,
            goal_conditions_total: total,
            path_len_agent: 0,
            path_len_expert: envs::alfred::expert_actions(t).map_or(0, |a| a.len()),
            fails: 0,
            executed_plan: String::new(),
            ground_truth_plan: ground_truth_plan(t, constants)
                .map(|p| p.to_plan_string())
                .unwrap_or_default(),
            plan_match: false,
            plan_prefix_match: false,
            parameters_match: false,
            ended_because: format!("error: {reason}"),
            seconds: 0.0,
        }
    }

    pub fn score(&self) -> EpisodeScore {
        EpisodeScore {
            success: self.success,
            conditions_met: self.goal_conditions_met,
            conditions_total: self.goal_conditions_total,
            steps: self.path_len_agent,
            expert_steps: self.path_len_expert,
        }
    }
}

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
        (Planner::SceneLlm(m), Some(t)) => m.describe(&t.tokens.frame_features(obs)?),
        _ => Ok(String::new()),
    }
}

/// After `step` found no object where the last Navigation of `context` led: drop that
/// Navigation and what followed it from `context`, record it as tried, and ask for another
/// place next. False when there is no Navigation to replace, or the places are used up.
fn other_place(
    context: &mut Vec<PlanStep>,
    search: &mut Option<Search>,
    step: &PlanStep,
    finds: bool,
    hidden: bool,
) -> bool {
    let name = step.to_string();
    let Some(at) = context.iter().rposition(|s| s.action == "Navigation") else {
        return false;
    };
    let s = match search {
        Some(s) if s.step == name => s,
        _ => search.insert(Search {
            step: name,
            tried: Vec::new(),
            asking: false,
            finds,
            hidden,
            reached: None,
        }),
    };
    s.hidden = hidden;
    // The context may read the walk to the place reached as the plan's first walk.
    let walked = s.reached.take().map_or_else(
        || context[at].to_string(),
        |r| format!("Navigation {}", r.place),
    );
    if s.tried.len() >= MAX_OTHER_PLACES {
        return false;
    }
    s.tried.push(walked);
    s.asking = true;
    context.truncate(at);
    true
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
    if let Planner::SceneLlm(_) = planner {
        // The scene tokens the model was trained on come from this look-around.
        body.look_around()?;
    }
    let start_saw = describe(planner, &mut body.sink, &body.obs)?;
    let start_scene = body.sink.as_ref().map(SceneTracker::scene_features);
    let start_seen = body
        .sink
        .as_ref()
        .map(|t| t.seen.clone())
        .unwrap_or_default();
    let start_supports = body
        .sink
        .as_ref()
        .map(|t| t.supports.clone())
        .unwrap_or_default();

    let mut done: Vec<PlanStep> = Vec::new();
    // What the planner reads as completed: `done`, less a Navigation that led where the next
    // step's object was not (and the steps after it), so the plan reads as if it had gone to
    // the new place at once, as every training plan does.
    let mut context: Vec<PlanStep> = Vec::new();
    let mut search: Option<Search> = None;
    let mut replans = 0usize;
    let mut log: Vec<HighLevelRecord> = Vec::new();
    let mut repeated = 0usize;
    let mut last_failed: Option<String> = None;
    // What ended the episode: the planner's Stop, a budget, a failing step, or else this.
    let mut ended = format!("{MAX_HIGH_LEVEL_STEPS} high-level steps were planned");
    for _ in 0..MAX_HIGH_LEVEL_STEPS {
        if body.exhausted() {
            ended = StepFailure::OutOfBudget.to_string();
            break;
        }
        let saw = if options.egocentric_update {
            describe(planner, &mut body.sink, &body.obs)?
        } else {
            start_saw.clone()
        };
        let step = match planner {
            Planner::Oracle => truth_steps.get(done.len()).cloned(),
            Planner::SceneLlm(m) => {
                let scene = match (&body.sink, options.scene_update) {
                    (Some(t), true) => t.scene_features(),
                    _ => start_scene.clone().unwrap_or_default(),
                };
                let names: Vec<String> = context.iter().map(ToString::to_string).collect();
                let (seen, supports) = match (&body.sink, options.scene_update) {
                    (Some(t), true) => (&t.seen, &t.supports),
                    _ => (&start_seen, &start_supports),
                };
                let retry = search
                    .as_ref()
                    .and_then(|s| s.retry_options(&constants.openable_class_list));
                let text = match (search.as_ref().filter(|s| s.asking), retry) {
                    (Some(s), _) => m.next_navigation(
                        &scene, seen, &saw, &goal_text, &names, &s.tried, s.hidden,
                    )?,
                    (None, Some(options)) => {
                        Some(m.choose_among(&scene, &saw, &goal_text, &names, &options)?)
                    }
                    (None, None) if options.seen_places => Some(
                        m.next_step_grounded(&scene, seen, supports, &saw, &goal_text, &names)?,
                    ),
                    (None, None) => {
                        Some(m.next_step_seeing(&scene, seen, &saw, &goal_text, &names)?)
                    }
                };
                match text {
                    Some(t) if t != "Stop" => parse_step(&t),
                    _ => None,
                }
            }
        };
        let Some(step) = step else {
            ended = "stop".to_string();
            break;
        };
        let first_action = body.log.len();
        let outcome = body.execute(&step)?;
        let failure = outcome.as_ref().err().map(ToString::to_string);
        log.push(HighLevelRecord {
            step: step.to_string(),
            saw,
            failure: failure.clone(),
            actions: body.log[first_action..].to_vec(),
        });
        if let (Some(f), Some(last)) = (hooks.on_step.as_mut(), log.last()) {
            f(last, goal.progress(&body.env().world_state()?));
        }
        if let Some(s) = search.as_mut() {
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
                if let Some(s) = search.take_if(|s| s.step == step.to_string()) {
                    s.found(&mut context);
                }
                done.push(step.clone());
                context.push(step);
                repeated = 0;
                last_failed = None;
            }
            Err(StepFailure::OutOfBudget) => {
                ended = StepFailure::OutOfBudget.to_string();
                break;
            }
            // A Navigation target never found is passed over: the next interaction searches
            // for its own object (a stove burner hidden under the pan to pick up, say).
            Err(StepFailure::NotFound(_)) if step.action == "Navigation" => {
                done.push(step.clone());
                context.push(step);
                repeated = 0;
                last_failed = None;
            }
            // The object is not where the plan went (a tomato looked for on the counter, in
            // the fridge): re-plan the place, the model naming the next likeliest one.
            Err(StepFailure::Unseen(class))
                if replans < MAX_REPLANS
                    && match planner {
                        Planner::SceneLlm(m) => {
                            let finds = !m.is_place(&class);
                            let shown = body.sink.as_ref().is_some_and(|t| {
                                t.seen.iter().any(|c| c.eq_ignore_ascii_case(&class))
                            });
                            other_place(&mut context, &mut search, &step, finds, finds && !shown)
                        }
                        Planner::Oracle => false,
                    } =>
            {
                last_failed = Some(step.to_string());
                repeated = 0;
                replans += 1;
            }
            Err(e) => {
                let name = step.to_string();
                repeated = if last_failed.as_deref() == Some(name.as_str()) {
                    repeated + 1
                } else {
                    1
                };
                last_failed = Some(name);
                if repeated >= MAX_REPEATED_FAILURES {
                    ended = format!("{step} failed {repeated} times: {e}");
                    break;
                }
            }
        }
    }
    let progress = goal.progress(&body.env().world_state()?);
    let executed = done
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join(", ");
    let truth_string = truth.to_plan_string();
    // Goal understanding is judged on what the agent set out to do, so the step the episode
    // ended on counts even when the controller could not complete it.
    let pursued = match last_failed.as_deref() {
        Some(step) if executed.is_empty() => step.to_string(),
        Some(step) => format!("{executed}, {step}"),
        None => executed.clone(),
    };
    let parameters_match = t.pddl_params.as_ref().is_some_and(|p| {
        envs::alfred::parameters_named(&pursued, t.task_type.as_deref().unwrap_or_default(), p)
            .all()
    });
    let result = EpisodeResult {
        task: t.task.clone(),
        repeat_idx: episode.repeat_idx,
        task_type: t.task_type.clone().unwrap_or_default(),
        goal_instruction: goal_text,
        success: progress.success(),
        goal_conditions_met: progress.met,
        goal_conditions_total: progress.total,
        path_len_agent: body.budget.steps,
        path_len_expert: envs::alfred::expert_actions(t)?.len(),
        fails: body.budget.fails,
        plan_match: envs::alfred::plans_match(&executed, &truth_string),
        plan_prefix_match: envs::alfred::plan_is_prefix(&executed, &truth_string),
        parameters_match,
        executed_plan: executed,
        ground_truth_plan: truth_string,
        ended_because: ended,
        seconds: started.elapsed().as_secs_f64(),
    };
    Ok((result, log))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn steps(plan: &str) -> Vec<PlanStep> {
        plan.split(", ")
            .filter_map(crate::planning::parse_step)
            .collect()
    }

    fn names(plan: &[PlanStep]) -> String {
        plan.iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join(", ")
    }

    #[test]
    fn at_a_reached_place_the_search_offers_its_opening_then_its_step() {
        let openable = ["Fridge", "Cabinet"].map(String::from);
        let mut context = steps("Navigation countertop, PickupObject knife, Navigation potato");
        let mut search = None;
        let slice = steps("SliceObject potato").remove(0);
        assert!(other_place(&mut context, &mut search, &slice, true, false));
        let s = search.as_mut().expect("a search begins");
        // Still walking: no retry yet.
        assert_eq!(s.retry_options(&openable), None);
        s.reached = Some(Reached {
            place: "fridge".into(),
            opened: false,
        });
        assert_eq!(
            s.retry_options(&openable),
            Some(vec![
                "OpenObject fridge".to_string(),
                "SliceObject potato".to_string()
            ])
        );
        s.reached = Some(Reached {
            place: "fridge".into(),
            opened: true,
        });
        assert_eq!(
            s.retry_options(&openable),
            Some(vec!["SliceObject potato".to_string()])
        );
        // A place that does not open offers the step alone.
        s.reached = Some(Reached {
            place: "sinkbasin".into(),
            opened: false,
        });
        assert_eq!(
            s.retry_options(&openable),
            Some(vec!["SliceObject potato".to_string()])
        );
        // The step finds nothing there either: the next place is asked for, not the step.
        context.extend(steps("Navigation sinkbasin"));
        assert!(other_place(&mut context, &mut search, &slice, true, false));
        let s = search.as_ref().expect("the search goes on");
        assert_eq!(s.retry_options(&openable), None);
        assert!(s.asking);

        // A cabinet that never came into view is a place: at a drawer the model is free to
        // use the drawer instead.
        let mut context = steps("Navigation cabinet");
        let mut search = None;
        let open = steps("OpenObject cabinet").remove(0);
        assert!(other_place(&mut context, &mut search, &open, false, false));
        let s = search.as_mut().expect("a search begins");
        s.reached = Some(Reached {
            place: "drawer".into(),
            opened: false,
        });
        assert_eq!(s.retry_options(&openable), None);
    }

    /// The context after a search for `step`, begun after `before`, reached `place`, the steps
    /// `there` were done and `step` succeeded.
    fn found_after(before: &str, step: &str, place: &str, there: &str) -> String {
        let mut context = steps(before);
        let mut search = None;
        let step = steps(step).remove(0);
        assert!(other_place(&mut context, &mut search, &step, true, false));
        let mut s = search.take().expect("a search begins");
        s.reached = Some(Reached {
            place: place.into(),
            opened: true,
        });
        context.extend(steps(there));
        s.found(&mut context);
        names(&context)
    }

    #[test]
    fn a_thing_found_where_the_search_went_reads_as_the_walk_to_it() {
        // The pot was not where "Navigation pot" led; it is in the fridge.
        assert_eq!(
            found_after(
                "Navigation sinkbasin, PickupObject dishsponge, Navigation pot",
                "PutObject dishsponge pot",
                "fridge",
                "Navigation fridge, OpenObject fridge"
            ),
            "Navigation sinkbasin, PickupObject dishsponge, Navigation pot, OpenObject fridge"
        );
        // A tomato first looked for on the counter: the walk to the fridge stays as it is.
        assert_eq!(
            found_after(
                "Navigation countertop",
                "PickupObject tomato",
                "fridge",
                "Navigation fridge, OpenObject fridge"
            ),
            "Navigation fridge, OpenObject fridge"
        );
    }

    #[test]
    fn another_place_drops_the_last_navigation_and_what_followed_it() {
        let mut context = steps(
            "Navigation countertop, PickupObject knife, Navigation fridge, OpenObject fridge",
        );
        let mut search = None;
        let tomato = steps("SliceObject tomato").remove(0);
        assert!(other_place(&mut context, &mut search, &tomato, true, false));
        assert_eq!(names(&context), "Navigation countertop, PickupObject knife");
        let s = search.as_ref().expect("a search begins");
        assert_eq!(s.tried, ["Navigation fridge"]);
        assert!(s.asking);

        // The next place found nothing either: it joins the tried ones, the search goes on.
        context.extend(steps("Navigation diningtable"));
        assert!(other_place(&mut context, &mut search, &tomato, true, false));
        assert_eq!(
            search.as_ref().map(|s| s.tried.clone()),
            Some(vec![
                "Navigation fridge".to_string(),
                "Navigation diningtable".to_string()
            ])
        );
        context.extend(steps("Navigation sinkbasin"));
        assert!(other_place(&mut context, &mut search, &tomato, true, false));
        // Three other places in all, then the step fails as before.
        context.extend(steps("Navigation cabinet"));
        assert!(!other_place(
            &mut context,
            &mut search,
            &tomato,
            true,
            false
        ));
        assert_eq!(
            names(&context),
            "Navigation countertop, PickupObject knife, Navigation cabinet"
        );
    }

    #[test]
    fn another_object_starts_its_own_search_and_a_plan_without_navigation_has_none() {
        let mut context = steps("Navigation fridge");
        let mut search = None;
        let apple = steps("PickupObject apple").remove(0);
        assert!(other_place(&mut context, &mut search, &apple, true, false));
        context.extend(steps("Navigation countertop, PickupObject apple"));
        let cup = steps("PutObject apple cup").remove(0);
        assert!(other_place(&mut context, &mut search, &cup, true, false));
        let s = search.as_ref().expect("the cup's search");
        assert_eq!(s.step, "PutObject apple cup");
        assert_eq!(s.tried, ["Navigation countertop"]);

        let mut bare = steps("OpenObject drawer");
        let mut none = None;
        assert!(!other_place(&mut bare, &mut none, &apple, true, false));
        assert!(none.is_none());
        assert_eq!(bare.len(), 1);
    }
}
