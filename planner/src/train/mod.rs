//! Training Scene-LLM as the paper does: stage 1 trains only the projection (and the boundary
//! embeddings) with the LLM frozen; stage 2 fine-tunes projection and LLM together. AdamW with
//! linear warm-up and cosine decay, global-norm gradient clipping, and checkpoints that hold the
//! weights *and* the optimiser moments, so a resumed run continues exactly where it stopped.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Tensor, Var};
use serde::{Deserialize, Serialize};
use tokenizers::Tokenizer;

use crate::backbone::Backbone;
use crate::error::{PlannerError, Result};
use crate::model::{LlamaConfig, ModelCard, Ops, SceneLlmModel};
use crate::vocab;

/// Which parameters train.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Stage {
    /// The projection and `[3D]`/`[/3D]` only; the LLM is frozen.
    One,
    /// Everything.
    Two,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub stage: Stage,
    pub learning_rate: f64,
    pub warmup_steps: usize,
    pub total_steps: usize,
    pub clip_norm: f64,
    pub weight_decay: f64,
}

impl TrainConfig {
    /// Linear warm-up to the peak, then cosine decay to a tenth of it at `total_steps`.
    pub fn learning_rate_at(&self, step: usize) -> f64 {
        if step < self.warmup_steps {
            return self.learning_rate * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = self.total_steps.saturating_sub(self.warmup_steps).max(1) as f64;
        let t = ((step - self.warmup_steps) as f64 / span).min(1.0);
        self.learning_rate * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * t).cos()))
    }
}

/// One supervised sequence: scene tokens (rows of voxel features, possibly none), the prompt
/// text after them, the answer the model must produce, then optionally more (prompt, answer)
/// segments of the same sequence (a whole plan). Every answer is supervised, and the end token
/// after the last one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Example {
    pub features: Vec<f32>,
    /// Goal tokens (rows of the goal encoder's states), read before the 3D tokens; empty when
    /// the goal is in the prompt's words.
    #[serde(default)]
    pub goal: Vec<f32>,
    pub prompt: String,
    pub answer: String,
    #[serde(default)]
    pub follow: Vec<(String, String)>,
}

/// What a checkpoint's `state.json` holds: the step, the model card (its fields at the top
/// level of the file, as before the card had a name) and the training schedule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    pub step: usize,
    #[serde(flatten)]
    pub card: ModelCard,
    pub train: TrainConfig,
}

impl TrainState {
    /// Sizes a model can be built from (checked before any allocation).
    pub fn validate(&self) -> std::result::Result<(), String> {
        self.card.validate()
    }
}

/// A model in training: the model, the schedule, the step and the optimiser's moments.
pub struct Trainer {
    model: SceneLlmModel,
    step: usize,
    train: TrainConfig,
    /// AdamW moments by parameter name.
    moments: HashMap<String, (Tensor, Tensor)>,
    /// Examples per forward and backward pass (None: the whole batch at once); a step's
    /// gradients are summed over its passes, so only memory changes.
    micro_batch: Option<usize>,
}

impl Trainer {
    /// Train `model` from step 0 with a fresh optimiser (stage 2 after stage 1, or a run
    /// that starts from another run's weights).
    pub fn on(model: SceneLlmModel, train: TrainConfig) -> Trainer {
        Trainer {
            model,
            step: 0,
            train,
            moments: HashMap::new(),
            micro_batch: None,
        }
    }

    /// A fresh `tiny` model with weights drawn from `seed` ([`SceneLlmModel::tiny`]).
    pub fn new(
        model: LlamaConfig,
        feature_dim: usize,
        tokenizer: Tokenizer,
        train: TrainConfig,
        seed: u64,
    ) -> Result<Trainer> {
        let model = SceneLlmModel::tiny(model, feature_dim, tokenizer, seed)?;
        Ok(Trainer::on(model, train))
    }

    /// A fresh projection on a pretrained base ([`SceneLlmModel::pretrained`]).
    pub fn pretrained(
        backbone: Backbone,
        feature_dim: usize,
        train: TrainConfig,
        seed: u64,
    ) -> Result<Trainer> {
        let model = SceneLlmModel::pretrained(backbone, feature_dim, seed)?;
        Ok(Trainer::on(model, train))
    }

    pub fn model(&self) -> &SceneLlmModel {
        &self.model
    }

    pub fn model_mut(&mut self) -> &mut SceneLlmModel {
        &mut self.model
    }

    pub fn into_model(self) -> SceneLlmModel {
        self.model
    }

    /// The model card of the model in training.
    pub fn card(&self) -> &ModelCard {
        self.model.card()
    }

    pub fn schedule(&self) -> &TrainConfig {
        &self.train
    }

    pub fn step_count(&self) -> usize {
        self.step
    }

    /// What `state.json` records of this run.
    pub fn state(&self) -> TrainState {
        TrainState {
            step: self.step,
            card: self.model.card().clone(),
            train: self.train.clone(),
        }
    }

    /// Mean next-token cross-entropy over the answer (and its end token).
    pub fn loss(&self, ex: &Example) -> Result<Tensor> {
        self.batch_loss(std::slice::from_ref(ex))
    }

    /// The mean of [`Trainer::batch_loss`] over `examples` in batches of `batch`, each batch
    /// weighted by its examples (the validation loss; no step is taken).
    pub fn mean_loss(&self, examples: &[Example], batch: usize) -> Result<f32> {
        let mut total = 0.0;
        for chunk in examples.chunks(batch.max(1)) {
            total += self.batch_loss(chunk)?.to_scalar::<f32>()? * chunk.len() as f32;
        }
        Ok(total / examples.len().max(1) as f32)
    }

    /// Mean cross-entropy over every answer token of the batch, in one forward pass: sequences
    /// are right-padded, and under the causal mask no real position attends to a pad.
    pub fn batch_loss(&self, batch: &[Example]) -> Result<Tensor> {
        Ok(self.batch_loss_counted(batch)?.0)
    }

    /// Pass `n` examples at a time through forward and backward ([`Trainer::step`]): the
    /// memory of the longest sequences grows with the pass, not with the batch.
    pub fn set_micro_batch(&mut self, n: Option<usize>) {
        self.micro_batch = n.filter(|&n| n > 0);
    }

    /// [`Trainer::batch_loss`] and the number of answer tokens it is the mean over.
    fn batch_loss_counted(&self, batch: &[Example]) -> Result<(Tensor, usize)> {
        let model = &self.model;
        let device = model.device();
        let mut rows = Vec::with_capacity(batch.len());
        let mut targets: Vec<u32> = Vec::new();
        let mut spans = Vec::with_capacity(batch.len());
        for (b, ex) in batch.iter().enumerate() {
            let rows_3d = model.prefix_rows(ex.goal.len(), ex.features.len());
            let mut text: Vec<u32> = Vec::new();
            let segments = std::iter::once((&ex.prompt, &ex.answer))
                .chain(ex.follow.iter().map(|(p, a)| (p, a)));
            let last = ex.follow.len();
            for (k, (prompt, answer)) in segments.enumerate() {
                text.extend(vocab::encode(model.tokenizer(), prompt)?);
                let mut answer = vocab::encode(model.tokenizer(), answer)?;
                if k == last {
                    answer.push(model.eos());
                }
                // The position whose output predicts answer[0].
                let Some(at) = (rows_3d + text.len()).checked_sub(1) else {
                    return Err(PlannerError::Tokenizer {
                        path: "<example>".into(),
                        message: "an answer with nothing before it to predict it from".into(),
                    });
                };
                spans.push((b, at, answer.len()));
                targets.extend_from_slice(&answer);
                text.extend(answer);
            }
            rows.push(model.inputs(&ex.goal, &ex.features, &text)?);
        }
        let t_max = rows.iter().map(|r| r.dims()[0]).max().unwrap_or(0);
        let hidden = model.card().model.hidden_size;
        let padded = rows
            .into_iter()
            .map(|r| {
                let pad = t_max - r.dims()[0];
                if pad == 0 {
                    Ok(r)
                } else {
                    let zeros = Tensor::zeros((pad, hidden), r.dtype(), device)?;
                    Ok(Tensor::cat(&[&r, &zeros], 0)?)
                }
            })
            .collect::<Result<Vec<_>>>()?;
        let x = Tensor::stack(&padded, 0)?;
        let states = model
            .llama
            .forward_hidden(&x, 0, None, Ops::Differentiable)?;
        let flat = states.reshape((batch.len() * t_max, hidden))?;
        let index: Vec<u32> = spans
            .iter()
            .flat_map(|&(b, first, len)| (first..first + len).map(move |p| (b * t_max + p) as u32))
            .collect();
        let index = Tensor::new(index.as_slice(), device)?;
        let predicted = model.llama.logits(&flat.index_select(&index, 0)?)?;
        let loss =
            candle_nn::loss::cross_entropy(&predicted, &Tensor::new(targets.as_slice(), device)?)?;
        Ok((loss, targets.len()))
    }

    /// One optimiser step on the mean token loss of `batch`; returns that loss.
    pub fn step(&mut self, batch: &[Example]) -> Result<f32> {
        if batch.is_empty() {
            return Ok(0.0);
        }
        let vars: Vec<(String, Var)> = self.model.trainable(self.train.stage == Stage::Two);
        // The gradient of the mean over every answer token of the batch: each pass's mean
        // weighted by its tokens, summed, over the batch's tokens.
        let mut summed: HashMap<String, Tensor> = HashMap::new();
        let (mut loss_sum, mut tokens) = (0.0f64, 0usize);
        for part in batch.chunks(self.micro_batch.unwrap_or(batch.len())) {
            let (loss, n) = self.batch_loss_counted(part)?;
            let grads = loss.backward()?;
            loss_sum += f64::from(loss.to_scalar::<f32>()?) * n as f64;
            tokens += n;
            for (name, v) in &vars {
                if let Some(g) = grads.get(v) {
                    let g = (g * n as f64)?;
                    let total = match summed.remove(name) {
                        Some(t) => (t + g)?,
                        None => g,
                    };
                    summed.insert(name.clone(), total);
                }
            }
        }
        let tokens_f = tokens.max(1) as f64;
        let mut grads: HashMap<String, Tensor> = HashMap::new();
        for (name, g) in summed {
            grads.insert(name, (g / tokens_f)?);
        }
        // Global-norm clipping.
        let mut sq = 0.0f64;
        for g in grads.values() {
            sq += f64::from(g.sqr()?.sum_all()?.to_scalar::<f32>()?);
        }
        let scale = (self.train.clip_norm / sq.sqrt().max(1e-12)).min(1.0);
        let lr = self.train.learning_rate_at(self.step);
        let (b1, b2, eps, wd) = (0.9f64, 0.999f64, 1e-8, self.train.weight_decay);
        let t = (self.step + 1) as i32;
        for (name, v) in vars {
            let Some(g) = grads.get(&name) else { continue };
            let g = (g * scale)?;
            let (m, s) = match self.moments.remove(&name) {
                Some(ms) => ms,
                None => (g.zeros_like()?, g.zeros_like()?),
            };
            let m = ((&m * b1)? + (&g * (1.0 - b1))?)?;
            let s = ((&s * b2)? + (g.sqr()? * (1.0 - b2))?)?;
            let m_hat = (&m / (1.0 - b1.powi(t)))?;
            let s_hat = (&s / (1.0 - b2.powi(t)))?;
            let update = (m_hat / (s_hat.sqrt()? + eps)?)?;
            let decayed = (v.as_tensor() * (1.0 - lr * wd))?;
            v.set(&(decayed - (update * lr)?)?)?;
            self.moments.insert(name, (m, s));
        }
        self.step += 1;
        Ok((loss_sum / tokens_f) as f32)
    }

    /// Save a checkpoint as one set ([`crate::checkpoint::save_set`]): the model's weights
    /// ([`SceneLlmModel`]'s files), `optimizer.safetensors` and `state.json`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        crate::checkpoint::save_set(dir, self.step, |at| {
            self.model.save_weights(at)?;
            let mut moments: HashMap<String, Tensor> = HashMap::new();
            for (name, (m, s)) in &self.moments {
                moments.insert(format!("{name}.m"), m.clone());
                moments.insert(format!("{name}.v"), s.clone());
            }
            candle_core::safetensors::save(&moments, at.join("optimizer.safetensors"))?;
            let path = at.join("state.json");
            let state =
                serde_json::to_string_pretty(&self.state()).map_err(|e| PlannerError::Table {
                    path: path.clone(),
                    message: e.to_string(),
                })?;
            std::fs::write(&path, state).map_err(|source| PlannerError::Io { path, source })
        })
    }

    /// Start a new run (step 0, fresh optimiser) from these weights: stage 2 after stage 1.
    pub fn restart(self, train: TrainConfig) -> Trainer {
        Trainer::on(self.model, train)
    }

    /// Continue from a checkpoint written by [`Trainer::save`], optionally with a new training
    /// config; a new stage starts its own schedule and optimiser at step 0.
    pub fn resume(dir: &Path, train: Option<TrainConfig>) -> Result<Trainer> {
        let files = crate::checkpoint::files(dir)?;
        let state = crate::checkpoint::state_in(&files)?;
        let model = SceneLlmModel::open(&files, state.card)?;
        let new_stage = train.as_ref().is_some_and(|t| t.stage != state.train.stage);
        let mut trainer = Trainer::on(model, train.unwrap_or(state.train));
        if new_stage {
            return Ok(trainer);
        }
        trainer.step = state.step;
        let moments = candle_core::safetensors::load(
            files.join("optimizer.safetensors"),
            trainer.model.device(),
        )?;
        for (name, m) in &moments {
            if let Some(base) = name.strip_suffix(".m") {
                if let Some(v) = moments.get(&format!("{base}.v")) {
                    trainer
                        .moments
                        .insert(base.to_string(), (m.clone(), v.clone()));
                }
            }
        }
        Ok(trainer)
    }
}

#[cfg(test)]
mod backbone_tests;
#[cfg(test)]
mod goal_token_tests;
#[cfg(test)]
mod tests;
