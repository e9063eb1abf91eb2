//! The high-level planner's side of the agent loop: Scene-LLM itself lives in
//! `planner::scene_llm`; here is the scene memory the loop feeds it, updated with every frame
//! the body sees.

use std::collections::BTreeSet;

use anyhow::Result;
use envs::Observation;
use planner::supports::{Places, Supports};
use planner::tokens::Tokenizer3d;
use planner::SceneMemory;

pub use planner::scene_llm::{ground_pickups, place_for_pickup, Query, SceneLlm};
pub use planner::step_classes::{grammar_steps, places, step_classes, step_words};
pub use planner::tokens::bundled as tokenizer_3d;

use crate::controller::FrameSink;

/// The scene memory on the token grid, updated with every frame the body sees.
pub struct SceneTracker {
    pub tokens: Tokenizer3d,
    pub memory: SceneMemory,
    /// Every object class some frame has shown.
    pub seen: BTreeSet<String>,
    /// What the frames have shown each object resting on.
    pub supports: Supports,
    places: Places,
}

impl SceneTracker {
    pub fn new(tokens: Tokenizer3d, places: Places) -> Result<SceneTracker> {
        let memory = tokens.memory()?;
        Ok(SceneTracker {
            tokens,
            memory,
            seen: BTreeSet::new(),
            supports: Supports::default(),
            places,
        })
    }

    pub fn scene_features(&self) -> Vec<f32> {
        self.tokens.scene_features(&self.memory)
    }
}

impl FrameSink for SceneTracker {
    fn frame(&mut self, obs: &Observation) -> Result<()> {
        let v = self.tokens.frame_voxels(obs)?;
        self.memory.update(&v)?;
        self.seen.extend(obs.visible_classes());
        self.supports.frame(obs, &self.places);
        Ok(())
    }
}
