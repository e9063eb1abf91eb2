//! The high-level planners the agent loop asks for "Next-step:": the Scene-LLM checkpoint
//! (with its egocentric "I saw" query) and the oracle that feeds the ground-truth plan.

use std::path::Path;

use anyhow::{Context, Result};
use candle_core::{IndexOp, Tensor};
use envs::alfred::{Constants, PlanStep};
use envs::Observation;
use planner::decode::{valid_steps, StepGrammar};
use planner::model::{Cache, Ops};
use planner::prompt::{StepWords, NEXT_STEP, STEP_END};
use planner::tokens::Tokenizer3d;
use planner::train::Trainer;
use planner::{vocab, SceneMemory, SemanticTable};

use crate::controller::FrameSink;

/// Every step the grammar allows: ALFRED's classes (and slices) as objects, receptacles by the
/// names plans use (`Sink`, `Bathtub` for the basins).
pub fn grammar_steps(constants: &Constants) -> Vec<String> {
    let (objects, receptacles) = step_classes(constants);
    valid_steps(&objects, &receptacles)
}

/// The class words the model speaks steps with, for every class a step may name.
pub fn step_words(constants: &Constants) -> StepWords {
    let (objects, receptacles) = step_classes(constants);
    StepWords::new(objects.iter().chain(&receptacles).map(String::as_str))
}

fn step_classes(constants: &Constants) -> (Vec<String>, Vec<String>) {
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
    (objects, receptacles)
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
    words: StepWords,
    /// The token that closes a step ([`STEP_END`]).
    step_end: u32,
}

/// Longest "I saw" answer, in tokens.
const MAX_DESCRIPTION_TOKENS: usize = 64;
/// Longest plan a static query builds.
const MAX_PLAN_STEPS: usize = 40;

impl ModelPlanner {
    pub fn load(dir: &Path, constants: &Constants) -> Result<ModelPlanner> {
        let trainer =
            Trainer::load_weights(dir).with_context(|| format!("loading {}", dir.display()))?;
        let words = step_words(constants);
        let step_end = trainer.tokenizer().token_to_id(STEP_END).with_context(|| {
            format!(
                "{}: the tokenizer has no {STEP_END:?} token to close a step",
                dir.join("tokenizer.json").display()
            )
        })?;
        let grammar = StepGrammar::new(grammar_steps(constants), step_end, |s| {
            vocab::encode(trainer.tokenizer(), &words.speak(s))
        })
        .with_context(|| format!("the step grammar of {}", dir.display()))?;
        Ok(ModelPlanner {
            trainer,
            grammar,
            words,
            step_end,
        })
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
        let spoken: Vec<String> = done.iter().map(|s| self.words.speak(s)).collect();
        let prompt = planner::prompt::planning_query(description, goal, &spoken).after;
        let prefix = self.prefix(scene, &prompt)?;
        let mut cache = Cache::default();
        let logits = self.next_logits(&prefix, 0, &mut cache)?;
        Ok(self.decode_step(logits, prefix.dims()[0], &mut cache)?.0)
    }

    /// The grammar's greedy step from `logits` (those after position `pos - 1`), feeding its
    /// tokens through the cache; returns the step and its token count.
    fn decode_step(
        &self,
        logits: Vec<f32>,
        pos: usize,
        cache: &mut Cache,
    ) -> Result<(String, usize)> {
        let mut first = Some(logits);
        let (step, tokens) = self
            .grammar
            .decode(|so_far| match (so_far.last(), first.take()) {
                (None, Some(l)) => Ok(l),
                (Some(&t), _) => {
                    self.next_logits(&self.embed(&[t])?, pos + so_far.len() - 1, cache)
                }
                (None, None) => unreachable_logits(),
            })?;
        Ok((step, tokens.len()))
    }

    /// A whole static plan: next steps until `Stop`, each answer fed back as a completed step.
    /// The query for each step extends the previous one by its answer, so one KV cache serves
    /// the whole plan (the same logits as asking [`ModelPlanner::next_step`] each time).
    pub fn static_plan(&self, scene: &[f32], description: &str, goal: &str) -> Result<Vec<String>> {
        let prompt = planner::prompt::planning_query(description, goal, &[]).after;
        let prefix = self.prefix(scene, &prompt)?;
        let mut cache = Cache::default();
        let mut logits = self.next_logits(&prefix, 0, &mut cache)?;
        let mut pos = prefix.dims()[0];
        let mut done: Vec<String> = Vec::new();
        let between: Vec<u32> = std::iter::once(self.step_end)
            .chain(vocab::encode(self.trainer.tokenizer(), NEXT_STEP)?)
            .collect();
        while done.len() < MAX_PLAN_STEPS {
            let (step, n) = self.decode_step(logits, pos, &mut cache)?;
            if step == "Stop" {
                break;
            }
            done.push(step);
            pos += n;
            logits = self.next_logits(&self.embed(&between)?, pos, &mut cache)?;
            pos += between.len();
        }
        Ok(done)
    }
}

/// The grammar asks for the first logits once only; a second ask is a bug, reported as data.
fn unreachable_logits() -> planner::Result<Vec<f32>> {
    Err(planner::PlannerError::Table {
        path: "<step grammar>".into(),
        message: "asked twice for a step's first logits".into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bundled() -> (ModelPlanner, Constants) {
        let statics = crate::data::StaticData::load(&envs::alfred::default_data_dir()).unwrap();
        let constants = statics.constants.as_ref().clone();
        let planner = ModelPlanner::load(&crate::data::default_checkpoint(), &constants).unwrap();
        (planner, constants)
    }

    #[test]
    fn a_static_plan_on_one_cache_equals_asking_step_by_step() {
        let (m, _) = bundled();
        let dim = m.trainer.state().feature_dim;
        // Scene tokens of no particular scene (pseudo-random), and none (text-only).
        let mut seed = 11u64;
        let scene: Vec<f32> = (0..24 * dim)
            .map(|_| {
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
                ((seed >> 40) as f32 / (1u64 << 24) as f32) - 0.5
            })
            .collect();
        for (features, goal) in [
            (&scene[..], "Put a washed apple in the fridge."),
            (&[][..], "Examine a CD by the light of a lamp."),
        ] {
            let description = "a fridge ahead, far; a counter top on the left, near";
            let plan = m.static_plan(features, description, goal).unwrap();
            let mut asked: Vec<String> = Vec::new();
            while asked.len() < MAX_PLAN_STEPS {
                let step = m.next_step(features, description, goal, &asked).unwrap();
                if step == "Stop" {
                    break;
                }
                asked.push(step);
            }
            assert_eq!(plan, asked, "{goal}");
            assert!(!plan.is_empty(), "{goal}");
        }
    }

    #[test]
    fn every_step_the_grammar_allows_is_spoken_distinctly() {
        let (m, constants) = bundled();
        let words = step_words(&constants);
        assert_eq!(
            words.speak("PutObject butterknife sinkbasin"),
            "PutObject butter knife sink basin"
        );
        // The grammar was built (no two steps tokenise alike) over every step.
        assert_eq!(m.grammar.steps().len(), grammar_steps(&constants).len());
    }
}
