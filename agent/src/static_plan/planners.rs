//! The static planners `scene-llm plan` scores, behind one trait: the Scene-LLM checkpoint
//! (with or without its 3D tokens) and the symbolic planner over the true initial state.

use std::collections::{BTreeMap, BTreeSet};

use anyhow::Result;
use envs::alfred::{Constants, Plan};
use planner::data::inputs::EpisodeInput;

use super::report::ChoiceCeiling;
use crate::planning::{Query, SceneLlm};

/// A static planner's whole plan for one episode, with what it knows about its choices.
#[derive(Default)]
pub struct Planned {
    pub steps: Vec<String>,
    /// Over every instance choice the templates allow (symbolic only).
    pub ceiling: Option<ChoiceCeiling>,
    /// The first steps of those choices, with how many choices give each (symbolic only).
    pub first_steps: BTreeMap<String, usize>,
}

/// Plans a whole episode from its start: no environment feedback, completed steps fed back.
pub trait StaticPlanner: Sync {
    /// `scene-llm`, `text-only` or `symbolic`, as reports name it.
    fn name(&self) -> &'static str;
    /// The plan of `input`'s episode under `goal`, from the start frame's `description`.
    fn plan(&self, input: &EpisodeInput, description: &str, goal: &str) -> Result<Planned>;
    /// The model behind it, if any (goal parses, unknown words, the model's own "I saw").
    fn model(&self) -> Option<&SceneLlm> {
        None
    }
}

/// The Scene-LLM checkpoint's static plan: the look-around's 3D tokens (or none, the paper's
/// text-only ablation), beam search, and each pickup's Navigation sent where the look-around
/// showed the object resting (`seen_places`).
pub struct ModelStatic<'a> {
    pub model: &'a SceneLlm,
    pub text_only: bool,
    pub beam: usize,
    pub seen_places: bool,
}

impl StaticPlanner for ModelStatic<'_> {
    fn name(&self) -> &'static str {
        if self.text_only {
            "text-only"
        } else {
            "scene-llm"
        }
    }

    fn plan(&self, input: &EpisodeInput, description: &str, goal: &str) -> Result<Planned> {
        // Text-only reads nothing of the scene: no classes either.
        let none = BTreeSet::new();
        let (scene, seen): (&[f32], _) = if self.text_only {
            (&[], &none)
        } else {
            (&input.scene, &input.seen)
        };
        let query = Query::new(scene, description, goal).seeing(seen);
        let mut steps = self.model.static_plan(&query, self.beam)?.0;
        if !self.text_only && self.seen_places {
            let goal_place = self.model.parse_goal(goal)?.map(|p| p.destination);
            crate::planning::ground_pickups(&mut steps, goal_place.as_deref(), &input.supports);
        }
        Ok(Planned {
            steps,
            ..Planned::default()
        })
    }

    fn model(&self) -> Option<&SceneLlm> {
        Some(self.model)
    }
}

/// Templates over the task's parameters and the true initial scene: the ceiling of what the
/// goal alone determines, with its figures over every instance choice.
pub struct Symbolic<'a> {
    pub constants: &'a Constants,
}

impl StaticPlanner for Symbolic<'_> {
    fn name(&self) -> &'static str {
        "symbolic"
    }

    fn plan(&self, input: &EpisodeInput, _description: &str, _goal: &str) -> Result<Planned> {
        let t = &input.trajectory;
        let truth = envs::alfred::ground_truth_plan(t, self.constants)?.to_plan_string();
        let g = envs::alfred::Goal::from_trajectory(t)?;
        let every: Vec<String> = planner::symbolic::plans_of_every_choice(&g, &input.state)
            .iter()
            .map(Plan::to_plan_string)
            .collect();
        let mut first_steps = BTreeMap::new();
        for p in &every {
            let first = p.split(", ").next().unwrap_or_default();
            *first_steps.entry(first.to_string()).or_default() += 1;
        }
        Ok(Planned {
            steps: planner::symbolic::plan(&g, &input.state)
                .map(|p| p.steps().map(ToString::to_string).collect())
                .unwrap_or_default(),
            ceiling: Some(ChoiceCeiling::of_episode(&every, &truth)),
            first_steps,
        })
    }
}
