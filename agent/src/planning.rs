//! The high-level planners the agent loop asks for "Next-step:": the Scene-LLM checkpoint
//! (with its egocentric "I saw" query) and the oracle that feeds the ground-truth plan.

use std::path::Path;

use anyhow::{Context, Result};
use candle_core::{IndexOp, Tensor};
use envs::alfred::{Constants, PlanStep};
use envs::Observation;
use planner::decode::{valid_steps, StepGrammar};
use planner::model::{Cache, Ops};
use planner::tokens::Tokenizer3d;
use planner::train::Trainer;
use planner::{vocab, SceneMemory, SemanticTable};

use crate::controller::FrameSink;

/// Every step the grammar allows: ALFRED's classes (and slices) as objects, receptacles by the
/// names plans use (`Sink`, `Bathtub` for the basins).
pub fn grammar_steps(constants: &Constants) -> Vec<String> {
    let mut objects: Vec<String> = constants.objects.clone();
    objects.extend(
        [
            "AppleSliced",
            "BreadSliced",
            "LettuceSliced",
            "PotatoSliced",
            "TomatoSliced",
            "Faucet",
        ]
        .map(String::from),
    );
    let mut receptacles: Vec<String> = constants.receptacles.clone();
    receptacles.extend(["Sink", "Bathtub"].map(String::from));
    valid_steps(&objects, &receptacles)
}

/// `"PutObject mug sink"` → the step (names kept lower-case; the controller matches any case).
pub fn parse_step(text: &str) -> Option<PlanStep> {
    let mut words = text.split_whitespace();
    let action = words.next()?.to_string();
    let object = words.next()?.to_string();
    let receptacle = words.next().map(str::to_string);
    Some(PlanStep {
        action,
        object,
        receptacle,
    })
}

/// The 3D tokenizer over the bundled semantic table.
pub fn bundled_tokenizer_3d() -> Result<Tokenizer3d> {
    let path = planner::semantic::bundled_path();
    let table =
        SemanticTable::load(&path).with_context(|| format!("loading {}", path.display()))?;
    Ok(Tokenizer3d::new(table)?)
}

/// The scene memory on the token grid, updated with every frame the body sees.
pub struct SceneTracker {
    pub tokens: Tokenizer3d,
    pub memory: SceneMemory,
}

impl SceneTracker {
    pub fn new(tokens: Tokenizer3d) -> Result<SceneTracker> {
        let memory = tokens.memory()?;
        Ok(SceneTracker { tokens, memory })
    }

    pub fn scene_features(&self) -> Vec<f32> {
        self.tokens.scene_features(&self.memory)
    }
}

impl FrameSink for SceneTracker {
    fn frame(&mut self, obs: &Observation) -> Result<()> {
        let v = self.tokens.frame_voxels(obs)?;
        self.memory.update(&v)?;
        Ok(())
    }
}

impl FrameSink for Option<SceneTracker> {
    fn frame(&mut self, obs: &Observation) -> Result<()> {
        match self {
            Some(t) => t.frame(obs),
            None => Ok(()),
        }
    }
}

/// A trained checkpoint with its step grammar.
pub struct ModelPlanner {
    pub trainer: Trainer,
    grammar: StepGrammar,
}

/// Longest "I saw" answer, in tokens.
const MAX_DESCRIPTION_TOKENS: usize = 64;
/// Longest plan a static query builds.
const MAX_PLAN_STEPS: usize = 40;

impl ModelPlanner {
    pub fn load(dir: &Path, constants: &Constants) -> Result<ModelPlanner> {
        let trainer =
            Trainer::load_weights(dir).with_context(|| format!("loading {}", dir.display()))?;
        let steps = grammar_steps(constants);
        let grammar = StepGrammar::new(steps, trainer.eos(), |s| {
            vocab::encode(trainer.tokenizer(), s)
        })?;
        Ok(ModelPlanner { trainer, grammar })
    }

    /// `[3D] features [/3D]` (if any) followed by the prompt's embeddings, as (T, H).
    fn prefix(&self, features: &[f32], prompt: &str) -> planner::Result<Tensor> {
        let device = self.trainer.device();
        let dim = self.trainer.state().feature_dim;
        let mut parts = Vec::new();
        if !features.is_empty() {
            let f = Tensor::from_slice(features, (features.len() / dim, dim), device)?;
            parts.push(self.trainer.projector.scene_block(&f)?);
        }
        parts.push(self.embed(&vocab::encode(self.trainer.tokenizer(), prompt)?)?);
        Ok(Tensor::cat(&parts, 0)?)
    }

    fn embed(&self, ids: &[u32]) -> planner::Result<Tensor> {
        let t = Tensor::new(ids, self.trainer.device())?.unsqueeze(0)?;
        Ok(self.trainer.llama.embed_ids(&t)?.squeeze(0)?)
    }

    /// Logits after `x` (T, H) at `pos`, through the cache.
    fn next_logits(&self, x: &Tensor, pos: usize, cache: &mut Cache) -> planner::Result<Vec<f32>> {
        let n = x.dims()[0];
        let logits =
            self.trainer
                .llama
                .forward_embeds(&x.unsqueeze(0)?, pos, Some(cache), Ops::Fused)?;
        Ok(logits.i((0, n - 1))?.to_vec1::<f32>()?)
    }

    /// The egocentric query: frame tokens, " I saw" → greedy text until the end token.
    pub fn describe(&self, frame_features: &[f32]) -> Result<String> {
        let prefix = self.prefix(frame_features, &planner::prompt::frame_query().after)?;
        let mut cache = Cache::default();
        let mut logits = self.next_logits(&prefix, 0, &mut cache)?;
        let mut out = Vec::new();
        for pos in prefix.dims()[0]..prefix.dims()[0] + MAX_DESCRIPTION_TOKENS {
            let best = logits
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map_or(self.trainer.eos(), |(i, _)| i as u32);
            if best == self.trainer.eos() {
                break;
            }
            out.push(best);
            logits = self.next_logits(&self.embed(&[best])?, pos, &mut cache)?;
        }
        self.trainer
            .tokenizer()
            .decode(&out, true)
            .map_err(|e| anyhow::anyhow!("decoding the description: {e}"))
    }

    /// One "Next-step:" answer under the step grammar.
    pub fn next_step(
        &self,
        scene: &[f32],
        description: &str,
        goal: &str,
        done: &[String],
    ) -> Result<String> {
        let prompt = planner::prompt::planning_query(description, goal, done).after;
        let prefix = self.prefix(scene, &prompt)?;
        let prefix_len = prefix.dims()[0];
        let mut cache = Cache::default();
        let (step, _) = self.grammar.decode(|so_far| {
            let (x, pos) = match so_far.last() {
                None => (prefix.clone(), 0),
                Some(&t) => (self.embed(&[t])?, prefix_len + so_far.len() - 1),
            };
            self.next_logits(&x, pos, &mut cache)
        })?;
        Ok(step)
    }

    /// A whole static plan: next steps until `Stop`, completed steps fed back.
    pub fn static_plan(&self, scene: &[f32], description: &str, goal: &str) -> Result<Vec<String>> {
        let mut done: Vec<String> = Vec::new();
        while done.len() < MAX_PLAN_STEPS {
            let step = self.next_step(scene, description, goal, &done)?;
            if step == "Stop" {
                break;
            }
            done.push(step);
        }
        Ok(done)
    }
}
