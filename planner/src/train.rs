//! Training Scene-LLM as the paper does: stage 1 trains only the projection (and the boundary
//! embeddings) with the LLM frozen; stage 2 fine-tunes projection and LLM together. AdamW with
//! linear warm-up and cosine decay, global-norm gradient clipping, and checkpoints that hold the
//! weights *and* the optimiser moments, so a resumed run continues exactly where it stopped.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use serde::{Deserialize, Serialize};
use tokenizers::Tokenizer;

use crate::backbone::{Backbone, Base};
use crate::error::{PlannerError, Result};
use crate::model::{AdapterFiles, Llama, LlamaConfig, LoraConfig, Ops, Projector};
use crate::tokens::TokenRecipe;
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

/// A checkpoint's model card: what the model is and how its inputs are made — everything
/// inference needs of a checkpoint, apart from the schedule it was trained with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelCard {
    pub model: LlamaConfig,
    pub feature_dim: usize,
    /// How the 3D tokens it reads are made.
    #[serde(default = "TokenRecipe::unrecorded")]
    pub tokens: TokenRecipe,
    /// Width of the goal tokens (the goal encoder's states); 0: the goal is read as words.
    #[serde(default)]
    pub goal_dim: usize,
    /// The "I saw" texts it was trained on (unrecorded: the plain ones of older checkpoints).
    #[serde(default)]
    pub saw: crate::saw::SawFormat,
    /// Whether its planning prompts hold the goal parser's ` Goal: …` sentence
    /// (`goal_parser.*` beside it, [`crate::goal_parse`]).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub goal_parse: bool,
    /// The language model it extends: `tiny` (its weights are this checkpoint's) or a
    /// pretrained base named by path and SHA-256.
    #[serde(default)]
    pub backbone: Backbone,
    /// The LoRA adapter stage 2 trains on the LLM's projections (`adapter/`, PEFT's layout).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lora: Option<LoraConfig>,
    /// A pretrained base fine-tuned whole: its weights are saved in `llm.safetensors`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub full_finetune: bool,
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

/// The folder of a checkpoint that holds its LoRA adapter, in PEFT's layout.
pub const ADAPTER: &str = "adapter";

/// The file of a checkpoint folder that names its current step folder.
pub const LATEST: &str = "latest";
/// Step folders are `step-` and the step, seven digits.
const STEP_PREFIX: &str = "step-";

impl TrainState {
    fn fresh(
        model: LlamaConfig,
        feature_dim: usize,
        train: TrainConfig,
        backbone: Backbone,
    ) -> Self {
        TrainState {
            step: 0,
            card: ModelCard {
                model,
                feature_dim,
                tokens: TokenRecipe::PAPER,
                goal_dim: 0,
                saw: crate::saw::SawFormat::Plain,
                goal_parse: false,
                backbone,
                lora: None,
                full_finetune: false,
            },
            train,
        }
    }

    /// Whether the checkpoint holds the LLM's weights (`llm.safetensors`): the tiny backbone's
    /// always, a pretrained base's only when it was fine-tuned whole.
    pub fn saves_llm(&self) -> bool {
        !self.card.backbone.is_pretrained() || self.card.full_finetune
    }

    /// Sizes a model can be built from (checked before any allocation).
    pub fn validate(&self) -> std::result::Result<(), String> {
        self.card
            .model
            .validate()
            .map_err(|m| format!("model: {m}"))?;
        for (field, v) in [
            ("feature_dim", self.card.feature_dim),
            ("goal_dim", self.card.goal_dim),
        ] {
            if v > 1 << 16 || (field == "feature_dim" && v == 0) {
                return Err(format!("{field} is {v}; it must be from 1 to 65536"));
            }
        }
        Ok(())
    }
}

/// The model, its parameters (LLM and projector kept apart, so stage 1 can freeze the LLM) and
/// the optimiser.
pub struct Trainer {
    pub llama: Llama,
    pub projector: Projector,
    /// The goal tokens' projection, `[goal]` / `[/goal]` included, when the model reads them.
    pub goal: Option<Projector>,
    llm: VarMap,
    proj: VarMap,
    goal_map: VarMap,
    /// The LoRA adapter's A and B (PEFT's names), when stage 2 trains one.
    lora: Option<VarMap>,
    tokenizer: Tokenizer,
    eos: u32,
    state: TrainState,
    /// AdamW moments by parameter name.
    moments: HashMap<String, (Tensor, Tensor)>,
    device: Device,
}

impl Trainer {
    /// A fresh `tiny` model with weights drawn from `seed` (candle's CPU generator cannot be
    /// seeded).
    pub fn new(
        model: LlamaConfig,
        feature_dim: usize,
        tokenizer: Tokenizer,
        train: TrainConfig,
        seed: u64,
    ) -> Result<Trainer> {
        let device = crate::model::device()?;
        let llm = VarMap::new();
        let llama = Llama::load(VarBuilder::from_varmap(&llm, DType::F32, &device), &model)?;
        seeded_init(&llm, seed, 0.02)?;
        let eos = tokenizer
            .token_to_id(vocab::EOS)
            .ok_or_else(|| PlannerError::Tokenizer {
                path: "<tokenizer>".into(),
                message: format!("no {} token", vocab::EOS),
            })?;
        let state = TrainState::fresh(model, feature_dim, train, Backbone::Tiny);
        Trainer::assemble(llama, llm, tokenizer, eos, state, seed, device)
    }

    /// A fresh projection (drawn from `seed`) on a pretrained base, frozen until stage 2
    /// attaches LoRA ([`Trainer::attach_lora`]) or fine-tunes it whole
    /// ([`Trainer::fine_tune_whole`]).
    pub fn pretrained(
        backbone: Backbone,
        feature_dim: usize,
        train: TrainConfig,
        seed: u64,
    ) -> Result<Trainer> {
        let device = crate::model::device()?;
        let base = Trainer::base(&backbone, &device)?;
        let state = TrainState::fresh(base.config.clone(), feature_dim, train, backbone);
        Trainer::on_base(base, state, seed, device)
    }

    fn base(backbone: &Backbone, device: &Device) -> Result<Base> {
        backbone.load(device)?.ok_or_else(|| PlannerError::Table {
            path: "--backbone".into(),
            message: "tiny has no pretrained weights to load".into(),
        })
    }

    /// Build on `base`: its weights become variables when `state.full_finetune`, else they
    /// stay constants (no gradient is kept for them).
    fn on_base(base: Base, state: TrainState, seed: u64, device: Device) -> Result<Trainer> {
        let llm = VarMap::new();
        let vb = if state.card.full_finetune {
            let mut data = llm
                .data()
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            for (name, t) in base.tensors {
                // f32 variables whatever the file stores (Hugging Face weights are often bf16).
                data.insert(name, Var::from_tensor(&t.to_dtype(DType::F32)?)?);
            }
            drop(data);
            VarBuilder::from_varmap(&llm, DType::F32, &device)
        } else {
            VarBuilder::from_tensors(base.tensors, DType::F32, &device)
        };
        let llama = Llama::load(vb, &base.config).map_err(|e| PlannerError::Table {
            path: state.card.backbone.name().into(),
            message: format!("weights do not fit its config: {e}"),
        })?;
        Trainer::assemble(llama, llm, base.tokenizer, base.eos, state, seed, device)
    }

    fn assemble(
        llama: Llama,
        llm: VarMap,
        tokenizer: Tokenizer,
        eos: u32,
        state: TrainState,
        seed: u64,
        device: Device,
    ) -> Result<Trainer> {
        let proj = VarMap::new();
        let projector = Projector::new(
            VarBuilder::from_varmap(&proj, DType::F32, &device),
            state.card.feature_dim,
            state.card.model.hidden_size,
        )?;
        seeded_init(&proj, seed ^ 0x9e37_79b9_7f4a_7c15, 0.02)?;
        Ok(Trainer {
            llama,
            projector,
            goal: None,
            llm,
            proj,
            goal_map: VarMap::new(),
            lora: None,
            tokenizer,
            eos,
            state,
            moments: HashMap::new(),
            device,
        })
    }

    /// Put a fresh LoRA adapter (A drawn from `seed`, B zero) on the LLM; stage 2 then trains
    /// it instead of the LLM's weights. Kept if the same adapter is already on.
    pub fn attach_lora(&mut self, cfg: LoraConfig, seed: u64) -> Result<()> {
        if let (Some(on), Some(_)) = (&self.state.card.lora, &self.lora) {
            if *on == cfg {
                return Ok(());
            }
            return Err(PlannerError::Table {
                path: "state.json".into(),
                message: format!(
                    "the model already carries a LoRA adapter of rank {} on {:?}; start a new                      run for another",
                    on.rank, on.targets
                ),
            });
        }
        if self.state.card.full_finetune {
            return Err(PlannerError::Table {
                path: "state.json".into(),
                message: "the base is fine-tuned whole; LoRA and full fine-tuning do not mix"
                    .into(),
            });
        }
        let map = VarMap::new();
        self.llama.attach_lora(
            &cfg,
            &VarBuilder::from_varmap(&map, DType::F32, &self.device),
            Path::new("--lora-targets"),
        )?;
        seeded_lora_init(&map, seed ^ 0xbb67_ae85_84ca_a73b)?;
        self.lora = Some(map);
        self.state.card.lora = Some(cfg);
        Ok(())
    }

    /// Make a pretrained base's weights trainable (stage 2 without LoRA): read it again as
    /// variables. A no-op for `tiny`, whose weights always train in stage 2.
    pub fn fine_tune_whole(&mut self) -> Result<()> {
        if self.state.saves_llm() {
            return Ok(());
        }
        if self.state.card.lora.is_some() {
            return Err(PlannerError::Table {
                path: "state.json".into(),
                message: "the model carries a LoRA adapter; LoRA and full fine-tuning do not mix"
                    .into(),
            });
        }
        let base = Trainer::base(&self.state.card.backbone, &self.device)?;
        let mut state = self.state.clone();
        state.card.full_finetune = true;
        let whole = Trainer::on_base(base, state, 0, self.device.clone())?;
        self.llama = whole.llama;
        self.llm = whole.llm;
        self.state.card.full_finetune = true;
        Ok(())
    }

    /// The same model for inference only: LoRA folded into the base weights.
    pub fn merged(mut self) -> Result<Trainer> {
        self.llama.merge_lora()?;
        self.lora = None;
        Ok(self)
    }

    pub fn tokenizer(&self) -> &Tokenizer {
        &self.tokenizer
    }

    /// Read the goal as goal tokens of width `dim` through a fresh projection drawn from
    /// `seed` (kept if the model already reads goal tokens of that width).
    pub fn enable_goal_tokens(&mut self, dim: usize, seed: u64) -> Result<()> {
        if self.goal.is_some() && self.state.card.goal_dim == dim {
            return Ok(());
        }
        if dim == 0 {
            return Err(PlannerError::Table {
                path: "state.json".into(),
                message: "goal tokens need a positive width (goal_dim)".into(),
            });
        }
        self.goal_map = VarMap::new();
        self.goal = Some(Projector::new(
            VarBuilder::from_varmap(&self.goal_map, DType::F32, &self.device),
            dim,
            self.state.card.model.hidden_size,
        )?);
        seeded_init(&self.goal_map, seed ^ 0x6a09_e667_f3bc_c908, 0.02)?;
        self.state.card.goal_dim = dim;
        Ok(())
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    pub fn eos(&self) -> u32 {
        self.eos
    }

    pub fn state(&self) -> &TrainState {
        &self.state
    }

    pub fn step_count(&self) -> usize {
        self.state.step
    }

    fn trainable(&self) -> Vec<(String, Var)> {
        let mut vars: Vec<(String, Var)> = Vec::new();
        let mut add = |prefix: &str, map: &VarMap| {
            let data = map
                .data()
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            vars.extend(
                data.iter()
                    .map(|(k, v)| (format!("{prefix}{k}"), v.clone())),
            );
        };
        add("projector.", &self.proj);
        add("goal.", &self.goal_map);
        if self.state.train.stage == Stage::Two {
            match &self.lora {
                Some(adapter) => add("lora.", adapter),
                None => add("llm.", &self.llm),
            }
        }
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        vars
    }

    /// Mean next-token cross-entropy over the answer (and its end token).
    pub fn loss(&self, ex: &Example) -> Result<Tensor> {
        self.batch_loss(std::slice::from_ref(ex))
    }

    /// `[goal] tokens [/goal]` (when there is a goal block), `[3D] tokens [/3D]` (when there are
    /// features), then the text, as (T, H).
    fn sequence(&self, ex: &Example, text: &[u32]) -> Result<Tensor> {
        let mut parts = Vec::new();
        if !ex.goal.is_empty() {
            parts.push(self.goal_block(&ex.goal)?);
        }
        if !ex.features.is_empty() {
            let rows = ex.features.len() / self.state.card.feature_dim;
            let f = Tensor::from_slice(
                &ex.features[..rows * self.state.card.feature_dim],
                (rows, self.state.card.feature_dim),
                &self.device,
            )?;
            parts.push(self.projector.scene_block(&f)?);
        }
        let ids = Tensor::new(text, &self.device)?.unsqueeze(0)?;
        parts.push(self.llama.embed_ids(&ids)?.squeeze(0)?);
        Ok(Tensor::cat(&parts, 0)?)
    }

    /// `[goal] projected goal tokens [/goal]`, (N + 2, H).
    pub fn goal_block(&self, goal: &[f32]) -> Result<Tensor> {
        let (Some(projector), dim) = (&self.goal, self.state.card.goal_dim) else {
            return Err(PlannerError::Table {
                path: "state.json".into(),
                message: "this model reads the goal as words; it has no goal projection".into(),
            });
        };
        let rows = goal.len() / dim;
        let g = Tensor::from_slice(&goal[..rows * dim], (rows, dim), &self.device)?;
        projector.scene_block(&g)
    }

    /// Rows before the text: the goal block and the 3D block.
    fn prefix_rows(&self, ex: &Example) -> usize {
        let block = |len: usize, dim: usize| if len == 0 { 0 } else { len / dim.max(1) + 2 };
        block(ex.goal.len(), self.state.card.goal_dim)
            + block(ex.features.len(), self.state.card.feature_dim)
    }

    /// Mean cross-entropy over every answer token of the batch, in one forward pass: sequences
    /// are right-padded, and under the causal mask no real position attends to a pad.
    pub fn batch_loss(&self, batch: &[Example]) -> Result<Tensor> {
        let mut rows = Vec::with_capacity(batch.len());
        let mut targets: Vec<u32> = Vec::new();
        let mut spans = Vec::with_capacity(batch.len());
        for (b, ex) in batch.iter().enumerate() {
            let rows_3d = self.prefix_rows(ex);
            let mut text: Vec<u32> = Vec::new();
            let segments = std::iter::once((&ex.prompt, &ex.answer))
                .chain(ex.follow.iter().map(|(p, a)| (p, a)));
            let last = ex.follow.len();
            for (k, (prompt, answer)) in segments.enumerate() {
                text.extend(vocab::encode(&self.tokenizer, prompt)?);
                let mut answer = vocab::encode(&self.tokenizer, answer)?;
                if k == last {
                    answer.push(self.eos);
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
            rows.push(self.sequence(ex, &text)?);
        }
        let t_max = rows.iter().map(|r| r.dims()[0]).max().unwrap_or(0);
        let hidden = self.state.card.model.hidden_size;
        let padded = rows
            .into_iter()
            .map(|r| {
                let pad = t_max - r.dims()[0];
                if pad == 0 {
                    Ok(r)
                } else {
                    let zeros = Tensor::zeros((pad, hidden), r.dtype(), &self.device)?;
                    Ok(Tensor::cat(&[&r, &zeros], 0)?)
                }
            })
            .collect::<Result<Vec<_>>>()?;
        let x = Tensor::stack(&padded, 0)?;
        let states = self
            .llama
            .forward_hidden(&x, 0, None, Ops::Differentiable)?;
        let flat = states.reshape((batch.len() * t_max, hidden))?;
        let index: Vec<u32> = spans
            .iter()
            .flat_map(|&(b, first, len)| (first..first + len).map(move |p| (b * t_max + p) as u32))
            .collect();
        let index = Tensor::new(index.as_slice(), &self.device)?;
        let predicted = self.llama.logits(&flat.index_select(&index, 0)?)?;
        Ok(candle_nn::loss::cross_entropy(
            &predicted,
            &Tensor::new(targets.as_slice(), &self.device)?,
        )?)
    }

    /// One optimiser step on the mean token loss of `batch`; returns that loss.
    pub fn step(&mut self, batch: &[Example]) -> Result<f32> {
        if batch.is_empty() {
            return Ok(0.0);
        }
        let loss = self.batch_loss(batch)?;
        let grads = loss.backward()?;
        let vars = self.trainable();
        // Global-norm clipping.
        let mut sq = 0.0f64;
        for (_, v) in &vars {
            if let Some(g) = grads.get(v) {
                sq += f64::from(g.sqr()?.sum_all()?.to_scalar::<f32>()?);
            }
        }
        let scale = (self.state.train.clip_norm / sq.sqrt().max(1e-12)).min(1.0);
        let lr = self.state.train.learning_rate_at(self.state.step);
        let (b1, b2, eps, wd) = (0.9f64, 0.999f64, 1e-8, self.state.train.weight_decay);
        let t = (self.state.step + 1) as i32;
        for (name, v) in vars {
            let Some(g) = grads.get(&v) else { continue };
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
        self.state.step += 1;
        Ok(loss.to_scalar::<f32>()?)
    }

    /// Save a checkpoint as one set: `llm.safetensors`, `projector.safetensors` (and
    /// `goal_projector.safetensors`), `optimizer.safetensors`, `state.json` and
    /// `tokenizer.json` go into a new folder `dir/step-NNNNNNN`, then the file `dir/latest` is
    /// switched to it atomically, and all but the last two step folders are removed. A kill at
    /// any point leaves `latest` naming a complete set.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| PlannerError::Io { path, source }
        };
        let name = format!("{STEP_PREFIX}{:07}", self.state.step);
        let at = dir.join(&name);
        if at.exists() {
            // Left by a kill during a save of this same step: not named by `latest`.
            std::fs::remove_dir_all(&at).map_err(io(&at))?;
        }
        std::fs::create_dir_all(&at).map_err(io(&at))?;
        if self.state.saves_llm() {
            self.llm.save(at.join("llm.safetensors"))?;
        }
        self.proj.save(at.join("projector.safetensors"))?;
        if let (Some(cfg), Some(map)) = (&self.state.card.lora, &self.lora) {
            let base = self.state.card.backbone.name();
            AdapterFiles::new(&at.join(ADAPTER)).write(cfg, Some(&base), map)?;
        }
        if self.goal.is_some() {
            self.goal_map.save(at.join("goal_projector.safetensors"))?;
        }
        let mut moments: HashMap<String, Tensor> = HashMap::new();
        for (name, (m, s)) in &self.moments {
            moments.insert(format!("{name}.m"), m.clone());
            moments.insert(format!("{name}.v"), s.clone());
        }
        candle_core::safetensors::save(&moments, at.join("optimizer.safetensors"))?;
        let state = serde_json::to_string_pretty(&self.state).map_err(|e| PlannerError::Table {
            path: at.join("state.json"),
            message: e.to_string(),
        })?;
        std::fs::write(at.join("state.json"), state).map_err(io(&at.join("state.json")))?;
        // A pretrained base's tokenizer is the base's own.
        if !self.state.card.backbone.is_pretrained() {
            self.tokenizer
                .save(at.join("tokenizer.json"), false)
                .map_err(|e| PlannerError::Tokenizer {
                    path: at.join("tokenizer.json"),
                    message: e.to_string(),
                })?;
        }
        for folder in [at.join(ADAPTER), at.clone()] {
            if !folder.is_dir() {
                continue;
            }
            for entry in std::fs::read_dir(&folder).map_err(io(&folder))? {
                let path = entry.map_err(io(&folder))?.path();
                if path.is_file() {
                    std::fs::File::open(&path)
                        .and_then(|f| f.sync_all())
                        .map_err(io(&path))?;
                }
            }
            envs::files::sync_dir(&folder).map_err(io(&folder))?;
        }
        let latest = dir.join(LATEST);
        envs::files::write_atomic(&latest, name.as_bytes()).map_err(io(&latest))?;
        // Keep this set and the one before it.
        let mut steps: Vec<(usize, PathBuf)> = std::fs::read_dir(dir)
            .map_err(io(dir))?
            .filter_map(|e| e.ok())
            .filter_map(|e| {
                let n = e
                    .file_name()
                    .to_str()?
                    .strip_prefix(STEP_PREFIX)?
                    .parse()
                    .ok()?;
                Some((n, e.path()))
            })
            .collect();
        steps.sort();
        let keep_from = steps
            .iter()
            .rposition(|(n, _)| *n < self.state.step)
            .unwrap_or(0);
        for (n, path) in &steps[..keep_from] {
            if *n != self.state.step {
                std::fs::remove_dir_all(path).map_err(io(path))?;
            }
        }
        Ok(())
    }

    /// Whether `dir` holds a checkpoint ([`Trainer::save`]'s sets, or a flat one).
    pub fn has_checkpoint(dir: &Path) -> bool {
        dir.join(LATEST).exists() || dir.join("state.json").exists()
    }

    /// The folder whose files make `dir`'s checkpoint: the step folder that `dir/latest`
    /// names, or `dir` itself for a flat checkpoint (the bundled one, older runs).
    pub fn checkpoint_files(dir: &Path) -> Result<PathBuf> {
        let latest = dir.join(LATEST);
        if !latest.exists() {
            return Ok(dir.to_path_buf());
        }
        let name = std::fs::read_to_string(&latest).map_err(|source| PlannerError::Io {
            path: latest.clone(),
            source,
        })?;
        let name = name.trim();
        let at = dir.join(name);
        if !name.starts_with(STEP_PREFIX) || name.contains(['/', '\\']) || !at.is_dir() {
            return Err(PlannerError::Table {
                path: latest,
                message: format!("names {name:?}, which is not a step folder beside it"),
            });
        }
        Ok(at)
    }

    /// The weights and tokenizer of a checkpoint, for inference: the optimiser file may be
    /// absent (bundled checkpoints leave it out).
    pub fn load_weights(dir: &Path) -> Result<Trainer> {
        Trainer::open(dir, None, false)
    }

    /// Record which "I saw" texts this model reads (saved with the next checkpoint).
    pub fn set_saw_format(&mut self, saw: crate::saw::SawFormat) {
        self.state.card.saw = saw;
    }

    /// Record whether its planning prompts hold the goal parser's sentence.
    pub fn set_goal_parse(&mut self, on: bool) {
        self.state.card.goal_parse = on;
    }

    /// Record how the 3D tokens this model reads are made (saved with the next checkpoint).
    pub fn set_token_recipe(&mut self, recipe: TokenRecipe) {
        self.state.card.tokens = recipe;
    }

    /// Start a new run (step 0, fresh optimiser) from these weights: stage 2 after stage 1.
    pub fn restart(mut self, train: TrainConfig) -> Trainer {
        self.state.train = train;
        self.state.step = 0;
        self.moments.clear();
        self
    }

    /// Continue from a checkpoint written by [`Trainer::save`], optionally with a new
    /// training config.
    pub fn resume(dir: &Path, train: Option<TrainConfig>) -> Result<Trainer> {
        Trainer::open(dir, train, true)
    }

    /// A checkpoint's `state.json`, checked, without its weights.
    pub fn read_state(dir: &Path) -> Result<TrainState> {
        let state_path = Trainer::checkpoint_files(dir)?.join("state.json");
        let text = std::fs::read_to_string(&state_path).map_err(|source| PlannerError::Io {
            path: state_path.clone(),
            source,
        })?;
        let state: TrainState = serde_json::from_str(&text).map_err(|e| PlannerError::Table {
            path: state_path.clone(),
            message: e.to_string(),
        })?;
        state.validate().map_err(|message| PlannerError::Table {
            path: state_path,
            message,
        })?;
        Ok(state)
    }

    fn open(dir: &Path, train: Option<TrainConfig>, with_optimizer: bool) -> Result<Trainer> {
        let mut state = Trainer::read_state(dir)?;
        let dir = &Trainer::checkpoint_files(dir)?;
        let state_path = dir.join("state.json");
        let new_stage = train.as_ref().is_some_and(|t| t.stage != state.train.stage);
        let train_config = train.clone().unwrap_or(state.train.clone());
        let mut trainer = if state.card.backbone.is_pretrained() {
            state.card.backbone.verify(&state_path)?;
            let device = crate::model::device()?;
            let base = Trainer::base(&state.card.backbone, &device)?;
            if base.config != state.card.model {
                return Err(PlannerError::Table {
                    path: state_path,
                    message: format!(
                        "its model config differs from the one {} describes",
                        state.card.backbone.name()
                    ),
                });
            }
            let mut fresh = state.clone();
            (fresh.train, fresh.card.lora) = (train_config, None);
            Trainer::on_base(base, fresh, 0, device)?
        } else {
            let tokenizer_path = dir.join("tokenizer.json");
            let tokenizer =
                Tokenizer::from_file(&tokenizer_path).map_err(|e| PlannerError::Tokenizer {
                    path: tokenizer_path,
                    message: e.to_string(),
                })?;
            Trainer::new(
                state.card.model.clone(),
                state.card.feature_dim,
                tokenizer,
                train_config,
                0,
            )?
        };
        if state.card.goal_dim > 0 {
            trainer.enable_goal_tokens(state.card.goal_dim, 0)?;
        }
        if let Some(cfg) = &state.card.lora {
            let files = AdapterFiles::new(&dir.join(ADAPTER));
            let on_disk = files.config()?;
            if on_disk != *cfg {
                return Err(PlannerError::Table {
                    path: files.dir.join("adapter_config.json"),
                    message: format!(
                        "rank {}, alpha {}, targets {:?} differ from state.json's rank {}, \
                         alpha {}, targets {:?}",
                        on_disk.rank,
                        on_disk.alpha,
                        on_disk.targets,
                        cfg.rank,
                        cfg.alpha,
                        cfg.targets
                    ),
                });
            }
            trainer.attach_lora(cfg.clone(), 0)?;
        }
        let mut maps = vec![(&mut trainer.proj, dir.join("projector.safetensors"))];
        if state.saves_llm() {
            maps.push((&mut trainer.llm, dir.join("llm.safetensors")));
        }
        if state.card.goal_dim > 0 {
            maps.push((
                &mut trainer.goal_map,
                dir.join("goal_projector.safetensors"),
            ));
        }
        let adapter_file = AdapterFiles::new(&dir.join(ADAPTER)).weights_file();
        if let Some(map) = trainer.lora.as_mut() {
            maps.push((map, adapter_file));
        }
        for (map, path) in maps {
            map.load(&path).map_err(|e| PlannerError::Table {
                message: format!("missing, truncated or mismatched weights: {e}"),
                path,
            })?;
        }
        if new_stage {
            state.step = 0; // a new stage starts its own schedule and optimiser
        } else if with_optimizer {
            let moments =
                candle_core::safetensors::load(dir.join("optimizer.safetensors"), &trainer.device)?;
            for (name, m) in &moments {
                if let Some(base) = name.strip_suffix(".m") {
                    if let Some(v) = moments.get(&format!("{base}.v")) {
                        trainer
                            .moments
                            .insert(base.to_string(), (m.clone(), v.clone()));
                    }
                }
            }
        }
        state.train = trainer.state.train.clone();
        trainer.state = state;
        Ok(trainer)
    }

    /// All parameters by name, for comparisons and export.
    pub fn parameters(&self) -> Result<Vec<(String, Vec<f32>)>> {
        let mut out = Vec::new();
        let none = VarMap::new();
        for (prefix, map) in [
            ("llm.", &self.llm),
            ("projector.", &self.proj),
            ("goal.", &self.goal_map),
            ("lora.", self.lora.as_ref().unwrap_or(&none)),
        ] {
            let data = map
                .data()
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            for (k, v) in data.iter() {
                out.push((
                    format!("{prefix}{k}"),
                    v.as_tensor().flatten_all()?.to_vec1::<f32>()?,
                ));
            }
        }
        out.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(out)
    }
}

/// SplitMix64, for initial weights that a seed reproduces.
struct SplitMix(u64);

impl SplitMix {
    /// Uniform in (0, 1).
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 + 1e-12
    }

    /// Normal(0, std) by Box–Muller.
    fn normal(&mut self, std: f64) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos() * std
    }
}

/// Set each of `map`'s variables, in name order, to the values `draw` gives (name, count).
fn fill(map: &VarMap, mut draw: impl FnMut(&str, &[usize]) -> Option<Vec<f32>>) -> Result<()> {
    let data = map
        .data()
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let v = &data[name];
        if let Some(values) = draw(name, v.as_tensor().dims()) {
            v.set(&Tensor::from_vec(
                values,
                v.as_tensor().shape(),
                v.as_tensor().device(),
            )?)?;
        }
    }
    Ok(())
}

/// Overwrite every parameter from a seeded normal(0, std) (norm weights, named `*norm*`, get 1).
fn seeded_init(map: &VarMap, seed: u64, std: f64) -> Result<()> {
    let mut rng = SplitMix(seed);
    fill(map, |name, dims| {
        let n = dims.iter().product();
        Some(if name.contains("norm") {
            vec![1.0; n]
        } else if name.ends_with("bias") {
            vec![0.0; n]
        } else {
            (0..n).map(|_| rng.normal(std) as f32).collect()
        })
    })
}

/// PEFT's LoRA initialisation from a seed: A Kaiming-uniform in ±1/√fan_in, B left at zero.
fn seeded_lora_init(map: &VarMap, seed: u64) -> Result<()> {
    let mut rng = SplitMix(seed);
    fill(map, |name, dims| {
        let (&[rank, fan_in], true) = (dims, name.contains(".lora_A.")) else {
            return None;
        };
        let bound = 1.0 / (fan_in as f64).sqrt();
        Some(
            (0..rank * fan_in)
                .map(|_| ((2.0 * rng.uniform() - 1.0) * bound) as f32)
                .collect(),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The model card's fields stay at the top level of `state.json`: the bundled checkpoint's
    /// file reads into a card, and writes back with the same fields (and its backbone, which
    /// files from before backbones were recorded leave out) that read back as the same state.
    #[test]
    fn the_model_card_sits_at_the_top_level_of_state_json() {
        let dir = Trainer::checkpoint_files(&envs::bundled::MODEL.require().unwrap()).unwrap();
        let text = std::fs::read_to_string(dir.join("state.json")).unwrap();
        let state: TrainState = serde_json::from_str(&text).unwrap();
        assert!(
            state.card.goal_dim > 0 && state.card.goal_parse,
            "{state:?}"
        );
        let written = serde_json::to_string_pretty(&state).unwrap();
        let keys = |json: &str| -> Vec<String> {
            let v: serde_json::Value = serde_json::from_str(json).unwrap();
            let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
            k.sort();
            k
        };
        let mut expected = keys(&text);
        expected.push("backbone".into());
        expected.sort();
        assert_eq!(keys(&written), expected);
        assert_eq!(serde_json::from_str::<TrainState>(&written).unwrap(), state);
    }

    #[test]
    fn a_state_that_names_no_token_recipe_read_the_coarse_tokens() {
        let state = r#"{"step": 3, "model": {"vocab_size": 10, "hidden_size": 8,
            "intermediate_size": 16, "num_layers": 1, "num_heads": 2, "num_kv_heads": 1,
            "rope_theta": 10000.0, "rms_norm_eps": 1e-5, "max_position": 64,
            "tie_embeddings": true, "rope_interleaved": false}, "feature_dim": 7,
            "train": {"stage": "Two", "learning_rate": 0.001, "warmup_steps": 1,
            "total_steps": 3, "clip_norm": 1.0, "weight_decay": 0.01}}"#;
        let s: TrainState = serde_json::from_str(state).unwrap();
        assert_eq!(s.card.tokens, TokenRecipe::COARSE);
        assert_eq!((s.card.tokens.resolution_m, s.step), (0.5, 3));
        let back: TrainState = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
        assert_eq!(back, s);
    }

    fn examples() -> Vec<Example> {
        let ex = |p: &str, a: &str| Example {
            features: vec![0.5; 2 * 6],
            goal: Vec::new(),
            prompt: p.into(),
            answer: a.into(),
            follow: Vec::new(),
        };
        vec![
            ex(
                "task : chill the apple . next - step :",
                "openobject fridge",
            ),
            ex(
                "task : heat the mug . next - step :",
                "openobject microwave",
            ),
            ex(
                "task : wash the plate . next - step :",
                "putobject plate sink",
            ),
        ]
    }

    fn trainer(stage: Stage) -> Trainer {
        let corpus: Vec<String> = examples()
            .iter()
            .map(|e| format!("{} {}", e.prompt, e.answer))
            .collect();
        let tok = vocab::word_level_tokenizer(corpus.iter().map(String::as_str), 1).unwrap();
        let mut cfg = LlamaConfig::tiny(tok.get_vocab_size(true));
        (
            cfg.hidden_size,
            cfg.intermediate_size,
            cfg.num_layers,
            cfg.num_heads,
            cfg.num_kv_heads,
        ) = (32, 64, 2, 4, 2);
        let train = TrainConfig {
            stage,
            learning_rate: 1e-2,
            warmup_steps: 3,
            total_steps: 40,
            clip_norm: 1.0,
            weight_decay: 0.0,
        };
        Trainer::new(cfg, 6, tok, train, 42).unwrap()
    }

    #[test]
    fn the_schedule_warms_up_then_decays() {
        let c = TrainConfig {
            stage: Stage::One,
            learning_rate: 1.0,
            warmup_steps: 4,
            total_steps: 104,
            clip_norm: 1.0,
            weight_decay: 0.0,
        };
        assert_eq!(c.learning_rate_at(0), 0.25);
        assert_eq!(c.learning_rate_at(3), 1.0);
        assert!((c.learning_rate_at(4) - 1.0).abs() < 1e-12);
        assert!(
            (c.learning_rate_at(54) - 0.55).abs() < 1e-9,
            "half way: 0.1 + 0.9·0.5"
        );
        assert!((c.learning_rate_at(104) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn a_padded_batch_scores_each_example_as_alone() {
        let t = trainer(Stage::Two);
        let data = examples();
        // Token counts of each answer (+ end token), to weight the per-example means.
        let weight =
            |e: &Example| (vocab::encode(t.tokenizer(), &e.answer).unwrap().len() + 1) as f64;
        let (mut sum, mut n) = (0.0, 0.0);
        for e in &data {
            let l = f64::from(t.loss(e).unwrap().to_scalar::<f32>().unwrap());
            sum += l * weight(e);
            n += weight(e);
        }
        let batched = f64::from(t.batch_loss(&data).unwrap().to_scalar::<f32>().unwrap());
        assert!((batched - sum / n).abs() < 1e-5, "{batched} vs {}", sum / n);
    }

    #[test]
    fn a_segmented_sequence_supervises_exactly_its_answers() {
        let t = trainer(Stage::Two);
        let ex = |p: &str, a: &str, follow: &[(&str, &str)]| Example {
            features: vec![0.5; 2 * 6],
            goal: Vec::new(),
            prompt: p.into(),
            answer: a.into(),
            follow: follow
                .iter()
                .map(|(q, a)| (q.to_string(), a.to_string()))
                .collect(),
        };
        let (p, a1, q, a2) = (
            "task : chill the apple .",
            "openobject fridge",
            "next - step :",
            "putobject plate sink",
        );
        // Mean loss × supervised tokens (answer words + the end token) = summed loss.
        let sum = |e: &Example, n: usize| {
            f64::from(t.loss(e).unwrap().to_scalar::<f32>().unwrap()) * n as f64
        };
        let segmented = sum(&ex(p, a1, &[(q, a2)]), 2 + 3 + 1);
        // The same text with the question supervised too, minus the question's own share
        // (worked out from two sequences that differ only in whether it is supervised).
        let all = sum(&ex(p, &format!("{a1} {q} {a2}"), &[]), 2 + 4 + 3 + 1);
        let from_q = sum(
            &ex(&format!("{p} {a1}"), &format!("{q} {a2}"), &[]),
            4 + 3 + 1,
        );
        let after_q = sum(&ex(&format!("{p} {a1} {q}"), a2, &[]), 3 + 1);
        let question = from_q - after_q;
        assert!(
            (segmented - (all - question)).abs() < 1e-4,
            "{segmented} vs {}",
            all - question
        );
    }

    #[test]
    fn stage_two_memorises_a_small_set() {
        let mut t = trainer(Stage::Two);
        let data = examples();
        let first = t.step(&data).unwrap();
        let mut last = first;
        for _ in 0..39 {
            last = t.step(&data).unwrap();
        }
        assert!(last < first * 0.2, "loss {first} → {last}");
    }

    #[test]
    fn stage_one_moves_only_the_projection() {
        let mut t = trainer(Stage::One);
        let before = t.parameters().unwrap();
        for _ in 0..3 {
            t.step(&examples()).unwrap();
        }
        let after = t.parameters().unwrap();
        for ((name, a), (_, b)) in before.iter().zip(&after) {
            if name.starts_with("llm.") {
                assert_eq!(a, b, "{name} changed in stage 1");
            }
        }
        let moved = before
            .iter()
            .zip(&after)
            .any(|((n, a), (_, b))| n.starts_with("projector.fc1") && a != b);
        assert!(moved, "the projection did not train");
    }

    #[test]
    fn a_resumed_run_equals_an_uninterrupted_one() {
        let dir = std::env::temp_dir().join(format!("resume-{}", std::process::id()));
        let data = examples();
        let mut straight = trainer(Stage::Two);
        for _ in 0..6 {
            straight.step(&data).unwrap();
        }
        let mut first = trainer(Stage::Two);
        for _ in 0..3 {
            first.step(&data).unwrap();
        }
        first.save(&dir).unwrap();
        let mut resumed = Trainer::resume(&dir, None).unwrap();
        assert_eq!(resumed.step_count(), 3);
        for _ in 0..3 {
            resumed.step(&data).unwrap();
        }
        assert_eq!(
            straight.parameters().unwrap(),
            resumed.parameters().unwrap()
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The set `latest` names is what loads: a save cut short (a step folder without the
    /// switch) leaves the previous set in force, and two sets are kept.
    #[test]
    fn a_checkpoint_is_a_set_switched_whole() {
        let dir = tempfile::tempdir().unwrap();
        let data = examples();
        let mut t = trainer(Stage::Two);
        for _ in 0..3 {
            t.step(&data).unwrap();
            t.save(dir.path()).unwrap();
        }
        let names = |d: &Path| {
            let mut n: Vec<String> = std::fs::read_dir(d)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            n.sort();
            n
        };
        assert_eq!(
            names(dir.path()),
            ["latest", "step-0000002", "step-0000003"]
        );
        let at3 = t.parameters().unwrap();
        // A kill during the save of step 4: its folder is half written, `latest` unchanged.
        t.step(&data).unwrap();
        let torn = dir.path().join("step-0000004");
        std::fs::create_dir(&torn).unwrap();
        std::fs::write(torn.join("state.json"), "{\"step\": 4").unwrap();
        let back = Trainer::resume(dir.path(), None).unwrap();
        assert_eq!(back.step_count(), 3);
        assert_eq!(back.parameters().unwrap(), at3);
        // Saving step 4 again replaces the torn folder.
        t.save(dir.path()).unwrap();
        assert_eq!(Trainer::resume(dir.path(), None).unwrap().step_count(), 4);
        std::fs::write(dir.path().join(LATEST), "../elsewhere").unwrap();
        let err = Trainer::resume(dir.path(), None).err().unwrap().to_string();
        assert!(err.contains("latest") && err.contains("elsewhere"), "{err}");
    }

    /// Sizes that once divided by zero or aborted on allocation are refused by field, before
    /// any weight is read.
    #[test]
    fn a_state_with_impossible_sizes_is_refused_by_field() {
        let dir = tempfile::tempdir().unwrap();
        let mut t = trainer(Stage::Two);
        t.step(&examples()).unwrap();
        t.save(dir.path()).unwrap();
        let at = Trainer::checkpoint_files(dir.path())
            .unwrap()
            .join("state.json");
        let good: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&at).unwrap()).unwrap();
        for (field, value, says) in [
            ("num_heads", 0u64, "num_heads is 0"),
            ("num_kv_heads", 3, "num_kv_heads 3"),
            ("hidden_size", 1 << 40, "hidden_size is"),
            ("vocab_size", 0, "vocab_size is 0"),
            ("feature_dim", 0, "feature_dim is 0"),
        ] {
            let mut bad = good.clone();
            if field == "feature_dim" {
                bad[field] = value.into();
            } else {
                bad["model"][field] = value.into();
            }
            std::fs::write(&at, bad.to_string()).unwrap();
            let err = Trainer::load_weights(dir.path()).err().unwrap().to_string();
            assert!(
                err.contains("state.json") && err.contains(says),
                "{field}: {err}"
            );
        }
    }
}

#[cfg(test)]
mod goal_token_tests {
    use super::*;

    fn trainer() -> Trainer {
        let words = [
            "next",
            "-",
            "step",
            ":",
            "openobject",
            "fridge",
            "microwave",
            ".",
        ];
        let tokenizer = vocab::word_level_tokenizer(words, 1).unwrap();
        let model = LlamaConfig {
            vocab_size: tokenizer.get_vocab_size(true),
            hidden_size: 16,
            intermediate_size: 32,
            num_layers: 1,
            num_heads: 2,
            num_kv_heads: 1,
            rope_theta: 10000.0,
            rms_norm_eps: 1e-5,
            max_position: 64,
            tie_embeddings: true,
            rope_interleaved: false,
        };
        let config = TrainConfig {
            stage: Stage::Two,
            learning_rate: 3e-2,
            warmup_steps: 1,
            total_steps: 100,
            clip_norm: 1.0,
            weight_decay: 0.0,
        };
        let mut t = Trainer::new(model, 6, tokenizer, config, 7).unwrap();
        t.enable_goal_tokens(4, 7).unwrap();
        t
    }

    /// Two sequences with the same words whose answers differ only by their goal tokens.
    fn examples() -> Vec<Example> {
        let ex = |goal: [f32; 8], a: &str| Example {
            features: Vec::new(),
            goal: goal.to_vec(),
            prompt: "next - step :".into(),
            answer: a.into(),
            follow: Vec::new(),
        };
        vec![
            ex([1., 0., 0., 0., 0., 1., 0., 0.], "openobject fridge"),
            ex([0., 0., 1., 0., 0., 0., 0., 1.], "openobject microwave"),
        ]
    }

    #[test]
    fn the_answer_can_come_from_the_goal_tokens_alone() {
        let mut t = trainer();
        let first = t.step(&examples()).unwrap();
        let mut last = first;
        for _ in 0..99 {
            last = t.step(&examples()).unwrap();
        }
        // Without the goal tokens the best loss is ln 2 / 3 = 0.231 per token (one of three
        // tokens is a coin toss); reading them gets well below it.
        assert!(last < 0.05, "loss {first} → {last}");
    }

    #[test]
    fn goal_projections_are_saved_and_read_back() {
        let mut t = trainer();
        t.step(&examples()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        t.save(dir.path()).unwrap();
        let back = Trainer::load_weights(dir.path()).unwrap();
        assert_eq!(back.state().card.goal_dim, 4);
        for ex in examples() {
            let (a, b) = (t.loss(&ex).unwrap(), back.loss(&ex).unwrap());
            assert_eq!(a.to_scalar::<f32>().unwrap(), b.to_scalar::<f32>().unwrap());
        }
        let names: Vec<String> = back
            .parameters()
            .unwrap()
            .into_iter()
            .map(|p| p.0)
            .collect();
        assert!(names.iter().any(|n| n.starts_with("goal.fc1")), "{names:?}");
        // A model without goal tokens refuses a goal block instead of ignoring it.
        let mut plain = examples()[0].clone();
        let words = Trainer::new(
            back.state().card.model.clone(),
            6,
            back.tokenizer().clone(),
            back.state().train.clone(),
            1,
        )
        .unwrap();
        assert!(words.loss(&plain).is_err());
        plain.goal.clear();
        assert!(words.loss(&plain).is_ok());
    }
}

#[cfg(test)]
mod backbone_tests {
    use super::*;
    use crate::backbone::BackboneSpec;

    fn config(stage: Stage) -> TrainConfig {
        TrainConfig {
            stage,
            learning_rate: 2e-2,
            warmup_steps: 2,
            total_steps: 40,
            clip_norm: 1.0,
            weight_decay: 0.0,
        }
    }

    fn examples() -> Vec<Example> {
        let ex = |f: f32, p: &str, a: &str| Example {
            features: vec![f; 2 * 6],
            goal: Vec::new(),
            prompt: p.into(),
            answer: a.into(),
            follow: Vec::new(),
        };
        vec![
            ex(0.5, "w1 w2 w3", "w4 w5"),
            ex(-0.5, "w1 w2 w3", "w6 w7"),
            ex(0.1, "w8 w9", "w10"),
        ]
    }

    /// Logits of a text-only sequence: what the base alone computes.
    fn text_logits(llama: &Llama) -> Vec<f32> {
        let ids = Tensor::new(&[3u32, 9, 4, 11, 5], &Device::Cpu)
            .unwrap()
            .unsqueeze(0)
            .unwrap();
        llama
            .forward_embeds(&llama.embed_ids(&ids).unwrap(), 0, None, Ops::Fused)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap()
    }

    fn base(dir: &Path) -> (Backbone, Llama) {
        let (original, _vars) = crate::model::tests::write_hf_checkpoint(dir, 2);
        (BackboneSpec::Hf(dir.into()).resolve().unwrap(), original)
    }

    #[test]
    fn stage_one_on_a_pretrained_base_leaves_it_bit_identical() {
        let dir = tempfile::tempdir().unwrap();
        let (backbone, original) = base(&dir.path().join("base"));
        let mut t = Trainer::pretrained(backbone, 6, config(Stage::One), 3).unwrap();
        assert_eq!(text_logits(&t.llama), text_logits(&original));
        let first = t.step(&examples()).unwrap();
        for _ in 0..5 {
            t.step(&examples()).unwrap();
        }
        assert!(t.loss(&examples()[0]).unwrap().to_scalar::<f32>().unwrap() < first);
        assert_eq!(text_logits(&t.llama), text_logits(&original));
        assert!(t
            .parameters()
            .unwrap()
            .iter()
            .all(|(n, _)| n.starts_with("projector.")));
        // Its checkpoint holds the projection, names the base, and copies nothing of it.
        let ckpt = dir.path().join("ckpt");
        t.save(&ckpt).unwrap();
        let files = Trainer::checkpoint_files(&ckpt).unwrap();
        assert!(!files.join("llm.safetensors").exists());
        assert!(!files.join("tokenizer.json").exists());
        let back = Trainer::load_weights(&ckpt).unwrap();
        assert_eq!(back.state().card.backbone, t.state().card.backbone);
        let ex = &examples()[1];
        assert_eq!(
            back.loss(ex).unwrap().to_scalar::<f32>().unwrap(),
            t.loss(ex).unwrap().to_scalar::<f32>().unwrap()
        );
    }

    #[test]
    fn lora_trains_reloads_exactly_and_merges_to_the_same_model() {
        let dir = tempfile::tempdir().unwrap();
        let (backbone, original) = base(&dir.path().join("base"));
        let mut t = Trainer::pretrained(backbone, 6, config(Stage::Two), 3).unwrap();
        let cfg = LoraConfig {
            rank: 4,
            alpha: 8.0,
            targets: vec!["q_proj".into(), "v_proj".into(), "gate_proj".into()],
            rslora: false,
        };
        t.attach_lora(cfg.clone(), 5).unwrap();
        // B starts at zero: the adapter changes nothing yet.
        assert_eq!(text_logits(&t.llama), text_logits(&original));
        let data = examples();
        let first = t.step(&data).unwrap();
        let mut last = first;
        for _ in 0..29 {
            last = t.step(&data).unwrap();
        }
        assert!(last < first * 0.5, "loss {first} → {last}");
        assert_ne!(text_logits(&t.llama), text_logits(&original));
        let names: Vec<String> = t.parameters().unwrap().into_iter().map(|p| p.0).collect();
        assert!(names.iter().all(|n| !n.starts_with("llm.")), "{names:?}");
        assert_eq!(
            names.iter().filter(|n| n.contains("lora_")).count(),
            2 * 3 * 2
        );

        let ckpt = dir.path().join("ckpt");
        t.save(&ckpt).unwrap();
        let files = Trainer::checkpoint_files(&ckpt).unwrap();
        assert!(!files.join("llm.safetensors").exists());
        assert_eq!(
            AdapterFiles::new(&files.join(ADAPTER)).config().unwrap(),
            cfg
        );
        let resumed = Trainer::resume(&ckpt, None).unwrap();
        let merged = Trainer::load_weights(&ckpt).unwrap().merged().unwrap();
        assert_eq!(merged.llama.adapted(), 0);
        for ex in &data {
            let own = t.loss(ex).unwrap().to_scalar::<f32>().unwrap();
            assert_eq!(resumed.loss(ex).unwrap().to_scalar::<f32>().unwrap(), own);
            let m = merged.loss(ex).unwrap().to_scalar::<f32>().unwrap();
            assert!((m - own).abs() < 1e-5, "merged {m} vs {own}");
        }
        // Training goes on from the saved moments as if never stopped.
        let mut straight = t;
        let mut resumed = resumed;
        straight.step(&data).unwrap();
        resumed.step(&data).unwrap();
        assert_eq!(
            straight.parameters().unwrap(),
            resumed.parameters().unwrap()
        );
    }

    #[test]
    fn a_base_fine_tuned_whole_saves_its_weights() {
        let dir = tempfile::tempdir().unwrap();
        let (backbone, original) = base(&dir.path().join("base"));
        let mut t = Trainer::pretrained(backbone, 6, config(Stage::Two), 3).unwrap();
        t.fine_tune_whole().unwrap();
        assert_eq!(text_logits(&t.llama), text_logits(&original));
        for _ in 0..3 {
            t.step(&examples()).unwrap();
        }
        assert_ne!(text_logits(&t.llama), text_logits(&original));
        let ckpt = dir.path().join("ckpt");
        t.save(&ckpt).unwrap();
        assert!(Trainer::checkpoint_files(&ckpt)
            .unwrap()
            .join("llm.safetensors")
            .exists());
        let back = Trainer::load_weights(&ckpt).unwrap();
        assert_eq!(text_logits(&back.llama), text_logits(&t.llama));
        let lora = LoraConfig {
            rank: 2,
            alpha: 2.0,
            targets: vec!["q_proj".into()],
            rslora: false,
        };
        let mut back = back;
        let e = back.attach_lora(lora, 1).unwrap_err().to_string();
        assert!(e.contains("do not mix"), "{e}");
    }

    /// Hugging Face weights stored in bf16 train whole as f32 variables.
    #[test]
    fn a_bf16_base_fine_tunes_whole() {
        let dir = tempfile::tempdir().unwrap();
        let at = dir.path().join("base");
        let _ = crate::model::tests::write_hf_checkpoint(&at, 2);
        let file = at.join("model.safetensors");
        let bf16: HashMap<String, Tensor> = candle_core::safetensors::load(&file, &Device::Cpu)
            .unwrap()
            .into_iter()
            .map(|(n, t)| (n, t.to_dtype(DType::BF16).unwrap()))
            .collect();
        candle_core::safetensors::save(&bf16, &file).unwrap();
        let backbone = BackboneSpec::Hf(at).resolve().unwrap();
        let mut t = Trainer::pretrained(backbone, 6, config(Stage::Two), 3).unwrap();
        t.fine_tune_whole().unwrap();
        let first = t.step(&examples()).unwrap();
        for _ in 0..4 {
            t.step(&examples()).unwrap();
        }
        assert!(t.loss(&examples()[0]).unwrap().to_scalar::<f32>().unwrap() < first);
        assert!(t
            .parameters()
            .unwrap()
            .iter()
            .any(|(n, _)| n.starts_with("llm.model.layers.1.mlp.up_proj")));
    }

    #[test]
    fn a_checkpoint_refuses_other_base_weights() {
        let dir = tempfile::tempdir().unwrap();
        let at = dir.path().join("base");
        let (backbone, _) = base(&at);
        let t = Trainer::pretrained(backbone, 6, config(Stage::One), 3).unwrap();
        let ckpt = dir.path().join("ckpt");
        t.save(&ckpt).unwrap();
        // Other weights of the same shapes in the same place.
        let _ = crate::model::tests::write_hf_checkpoint(&at, 2);
        let e = Trainer::load_weights(&ckpt).err().unwrap().to_string();
        assert!(
            e.contains("state.json") && e.contains("model.safetensors") && e.contains("SHA-256"),
            "{e}"
        );
    }
}
