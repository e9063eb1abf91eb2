//! The goal as the model reads it: the encoder's token states, the parser's reading and the
//! steps that reading allows, cached per goal (an episode asks with one goal at every step).

use std::collections::BTreeSet;
use std::sync::Arc;

use super::{SceneLlm, GOAL_CACHE};
use crate::decode::StepMask;
use crate::error::Result;
use crate::goal_parse::ReadGoal;
use crate::goal_steps::StepFilter;
use crate::model::RowCache;
use crate::text_encoder::TextEncoder;

/// What one goal gives every query of its episode.
#[derive(Clone)]
pub(super) struct GoalEntry {
    pub(super) states: Vec<f32>,
    pub(super) read: Option<ReadGoal>,
    /// The reading's filter and the steps it allows, when the planner keeps to it.
    pub(super) kept: Option<(StepFilter, Arc<StepMask>)>,
    /// The row decoder's keys and values of the goal block, which every planning prompt of
    /// the goal starts with.
    pub(super) rows: Option<Arc<RowCache>>,
}

impl SceneLlm {
    /// The goal's token states, its reading (when the model reads one) and the steps it
    /// allows, cached.
    pub(super) fn goal_entry(&self, encoder: &TextEncoder, goal: &str) -> Result<GoalEntry> {
        let cached = envs::sync::lock(&self.goal_cache).get(goal).cloned();
        if let Some(c) = cached {
            return Ok(c);
        }
        let states = encoder.token_states(goal)?;
        let read = match &self.goal_parser {
            Some(p) => Some(p.read(&states)?),
            None => None,
        };
        let kept = match &read {
            Some(r) if self.keep_to_goal => {
                let filter = StepFilter::new(r, crate::goal_steps::MIN_CONFIDENCE);
                let mask = Arc::new(self.grammar.mask(|step| filter.allows(step)));
                Some((filter, mask))
            }
            _ => None,
        };
        let rows = if self.reads_goal_tokens() {
            self.goal_rows(&states)?.map(Arc::new)
        } else {
            None
        };
        let entry = GoalEntry {
            states,
            read,
            kept,
            rows,
        };
        let mut cache = envs::sync::lock(&self.goal_cache);
        // A few workers' episodes at a time; a long run does not grow it.
        if cache.len() >= GOAL_CACHE {
            cache.clear();
        }
        cache.insert(goal.to_string(), entry.clone());
        Ok(entry)
    }

    /// The steps decoding may choose for `goal` when the scene has shown `seen` (None: any
    /// the grammar allows).
    pub(super) fn goal_mask(
        &self,
        goal: &str,
        seen: &BTreeSet<String>,
    ) -> Result<Option<Arc<StepMask>>> {
        let entry = match &self.goal_encoder {
            Some(e) if self.keeps_to_goal() => self.goal_entry(e, goal)?,
            _ => return Ok(None),
        };
        let (Some(read), Some((base, base_mask))) = (&entry.read, entry.kept) else {
            return Ok(None);
        };
        let filter = StepFilter::in_scene(read, crate::goal_steps::MIN_CONFIDENCE, seen);
        if filter == base {
            return Ok(Some(base_mask));
        }
        let mut masks = envs::sync::lock(&self.masks);
        if let Some(m) = masks.get(&filter) {
            return Ok(Some(m.clone()));
        }
        if masks.len() >= GOAL_CACHE {
            masks.clear();
        }
        let mask = Arc::new(self.grammar.mask(|step| filter.allows(step)));
        masks.insert(filter, mask.clone());
        Ok(Some(mask))
    }
}
