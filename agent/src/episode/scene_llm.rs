//! Scene-LLM in the loop: it owns the scene memory the body's frames update, describes the
//! current frame, asks the model for the next step, and runs the search for a step's object
//! that never came into view where the plan led.

use std::collections::BTreeSet;

use anyhow::Result;
use envs::alfred::{Constants, PlanStep, StepAction};
use envs::Observation;
use planner::supports::Supports;

use super::search::{other_place, Reached, Search};
use super::{LoopOptions, LoopPlanner};
use crate::controller::FrameSink;
use crate::planning::{Query, SceneLlm, SceneTracker};

/// What the loop keeps of the start: the first frame's "I saw" (read at every step by the
/// ablation without the egocentric update), and the look-around's scene tokens, classes and
/// supports (read by the ablation without the scene update).
struct Start {
    saw: String,
    scene: Vec<f32>,
    seen: BTreeSet<String>,
    supports: Supports,
}

/// Scene-LLM as a loop planner.
pub struct SceneLlmLoop<'m> {
    model: &'m SceneLlm,
    options: LoopOptions,
    constants: &'m Constants,
    goal: String,
    tracker: SceneTracker,
    start: Option<Start>,
    /// What the model reads as completed: the steps done, less a Navigation that led where the
    /// next step's object was not (and the steps after it), so the plan reads as if it had gone
    /// to the new place at once, as every training plan does.
    context: Vec<PlanStep>,
    search: Option<Search>,
    /// The last frame tokens described and their "I saw": the same frame again (the start's
    /// frame at the first step, a frame no failed action changed) is not described again.
    last_saw: Option<(Vec<f32>, String)>,
}

impl<'m> SceneLlmLoop<'m> {
    pub fn new(
        model: &'m SceneLlm,
        options: LoopOptions,
        constants: &'m Constants,
        goal: String,
    ) -> Result<SceneLlmLoop<'m>> {
        Ok(SceneLlmLoop {
            model,
            options,
            constants,
            goal,
            tracker: SceneTracker::new(model.tokenizer_3d()?, model.support_classes().clone())?,
            start: None,
            context: Vec::new(),
            search: None,
            last_saw: None,
        })
    }

    /// The egocentric query on `obs` (greedy decoding: the same tokens give the same text).
    fn saw(&mut self, obs: &Observation) -> Result<String> {
        let features = self.tracker.tokens.frame_features(obs)?;
        if let Some((last, text)) = &self.last_saw {
            if *last == features {
                return Ok(text.clone());
            }
        }
        let text = self.model.describe(&features)?;
        self.last_saw = Some((features, text.clone()));
        Ok(text)
    }
}

impl FrameSink for SceneLlmLoop<'_> {
    fn frame(&mut self, obs: &Observation) -> Result<()> {
        self.tracker.frame(obs)
    }
}

impl LoopPlanner for SceneLlmLoop<'_> {
    /// The scene tokens the model was trained on come from a look-around.
    fn looks_around(&self) -> bool {
        true
    }

    fn memory(&self) -> Option<&planner::SceneMemory> {
        Some(&self.tracker.memory)
    }

    fn start(&mut self, obs: &Observation) -> Result<()> {
        self.start = Some(Start {
            saw: self.saw(obs)?,
            scene: self.tracker.scene_features(),
            seen: self.tracker.seen.clone(),
            supports: self.tracker.supports.clone(),
        });
        Ok(())
    }

    fn describe(&mut self, obs: &Observation) -> Result<String> {
        match &self.start {
            Some(s) if !self.options.egocentric_update => Ok(s.saw.clone()),
            _ => self.saw(obs),
        }
    }

    /// Another place while a search asks for one, a choice between the searched step and the
    /// place's opening at the place reached, else the model's next step.
    fn next_step(&mut self, saw: &str, _done: &[PlanStep]) -> Result<Option<PlanStep>> {
        let (scene, seen, supports) = match (&self.start, self.options.scene_update) {
            (Some(s), false) => (s.scene.clone(), &s.seen, &s.supports),
            _ => (
                self.tracker.scene_features(),
                &self.tracker.seen,
                &self.tracker.supports,
            ),
        };
        let names: Vec<String> = self.context.iter().map(ToString::to_string).collect();
        let retry = self
            .search
            .as_ref()
            .and_then(|s| s.retry_options(&self.constants.openable_class_list));
        let query = Query {
            scene: &scene,
            seen,
            supports: self.options.seen_places.then_some(supports),
            description: saw,
            goal: &self.goal,
            done: &names,
        };
        let m = self.model;
        let text = match (self.search.as_ref().filter(|s| s.asking), retry) {
            (Some(s), _) => m.next_navigation(&query, &s.tried, s.hidden)?,
            (None, Some(options)) => Some(m.choose_among(&query, &options)?),
            (None, None) => Some(m.next_step(&query)?),
        };
        Ok(match text {
            Some(t) if t != "Stop" => PlanStep::parse(&t),
            _ => None,
        })
    }

    /// The search's bookkeeping: the place a search asked for is reached, an opening there is
    /// noted, and the searched step succeeding ends the search.
    fn outcome(&mut self, step: &PlanStep, ok: bool) {
        if let Some(s) = self.search.as_mut() {
            if ok {
                if s.asking {
                    s.reached = Some(Reached {
                        place: step.object.clone(),
                        opened: false,
                    });
                } else if let Some(r) = s.reached.as_mut() {
                    r.opened |= step.is(StepAction::OpenObject);
                }
            }
            s.asking = false;
        }
        if ok {
            if let Some(s) = self.search.take_if(|s| s.step == step.to_string()) {
                s.found(&mut self.context);
            }
        }
    }

    fn completed(&mut self, step: &PlanStep) {
        self.context.push(step.clone());
    }

    /// A thing (not a place) no frame has shown is likelier inside something closed.
    fn look_elsewhere(&mut self, step: &PlanStep, class: &str) -> bool {
        let finds = !self.model.is_place(class);
        let shown = self
            .tracker
            .seen
            .iter()
            .any(|c| c.eq_ignore_ascii_case(class));
        other_place(
            &mut self.context,
            &mut self.search,
            step,
            finds,
            finds && !shown,
        )
    }
}
