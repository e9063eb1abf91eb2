//! Scene-LLM's model, as candle-transformers' llava holds its own: the language model, the
//! projection of the 3D tokens (and of the goal tokens) into its embedding space, the
//! tokenizer and the model card, with one function that lays out the multimodal inputs.
//! Inference ([`crate::scene_llm::SceneLlm`]) and training ([`crate::train::Trainer`]) each
//! own one.

use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use tokenizers::Tokenizer;

use super::init::{seeded_init, seeded_lora_init};
use super::{word_init, AdapterFiles, Llama, LlamaConfig, LoraConfig, ModelCard, Projector};
use crate::backbone::{Backbone, Base};
use crate::checkpoint::ADAPTER;
use crate::error::{PlannerError, Result};
use crate::semantic::{class_phrase, SemanticTable};
use crate::vocab;

/// The language model, the projections and their parameters (LLM, projection, goal
/// projection and adapter kept apart, so stage 1 can freeze the LLM).
pub struct SceneLlmModel {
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
    card: ModelCard,
    device: Device,
}

impl SceneLlmModel {
    /// A fresh `tiny` model with weights drawn from `seed`.
    pub fn tiny(
        model: LlamaConfig,
        feature_dim: usize,
        tokenizer: Tokenizer,
        seed: u64,
    ) -> Result<SceneLlmModel> {
        let device = super::device()?;
        let llm = VarMap::new();
        let llama = Llama::load(VarBuilder::from_varmap(&llm, DType::F32, &device), &model)?;
        seeded_init(&llm, seed, 0.02)?;
        let eos = tokenizer
            .token_to_id(vocab::EOS)
            .ok_or_else(|| PlannerError::Tokenizer {
                path: "<tokenizer>".into(),
                message: format!("no {} token", vocab::EOS),
            })?;
        let card = ModelCard::fresh(model, feature_dim, Backbone::Tiny);
        SceneLlmModel::assemble(llama, llm, tokenizer, eos, card, seed, device)
    }

    /// A fresh projection (drawn from `seed`) on a pretrained base, frozen until stage 2
    /// attaches LoRA ([`SceneLlmModel::attach_lora`]) or fine-tunes it whole
    /// ([`SceneLlmModel::fine_tune_whole`]).
    pub fn pretrained(backbone: Backbone, feature_dim: usize, seed: u64) -> Result<SceneLlmModel> {
        let device = super::device()?;
        let base = SceneLlmModel::base(&backbone, &device)?;
        let card = ModelCard::fresh(base.config.clone(), feature_dim, backbone);
        SceneLlmModel::on_base(base, card, seed, device)
    }

    fn base(backbone: &Backbone, device: &Device) -> Result<Base> {
        backbone.load(device)?.ok_or_else(|| PlannerError::Table {
            path: "--backbone".into(),
            message: "tiny has no pretrained weights to load".into(),
        })
    }

    /// Build on `base`: its weights become variables when `card.full_finetune`, else they stay
    /// constants (no gradient is kept for them).
    fn on_base(base: Base, card: ModelCard, seed: u64, device: Device) -> Result<SceneLlmModel> {
        let llm = VarMap::new();
        let vb = if card.full_finetune {
            let mut data = envs::sync::lock(llm.data());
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
            path: card.backbone.name().into(),
            message: format!("weights do not fit its config: {e}"),
        })?;
        SceneLlmModel::assemble(llama, llm, base.tokenizer, base.eos, card, seed, device)
    }

    fn assemble(
        llama: Llama,
        llm: VarMap,
        tokenizer: Tokenizer,
        eos: u32,
        card: ModelCard,
        seed: u64,
        device: Device,
    ) -> Result<SceneLlmModel> {
        let proj = VarMap::new();
        let projector = Projector::new(
            VarBuilder::from_varmap(&proj, DType::F32, &device),
            card.feature_dim,
            card.model.hidden_size,
        )?;
        seeded_init(&proj, seed ^ 0x9e37_79b9_7f4a_7c15, 0.02)?;
        Ok(SceneLlmModel {
            llama,
            projector,
            goal: None,
            llm,
            proj,
            goal_map: VarMap::new(),
            lora: None,
            tokenizer,
            eos,
            card,
            device,
        })
    }

    /// A checkpoint's model (`dir` or the step folder its `latest` names), for inference: the
    /// optimiser file may be absent (bundled checkpoints leave it out).
    pub fn load(dir: &Path) -> Result<SceneLlmModel> {
        let files = crate::checkpoint::files(dir)?;
        let card = crate::checkpoint::state_in(&files)?.card;
        SceneLlmModel::open(&files, card)
    }

    /// The model `card` describes, with the weights of the checkpoint files in `dir`.
    pub(crate) fn open(dir: &Path, card: ModelCard) -> Result<SceneLlmModel> {
        let state_path = dir.join("state.json");
        let card = ModelCard {
            backbone: card.backbone.anchored(dir),
            ..card
        };
        let mut model = if card.backbone.is_pretrained() {
            card.backbone.verify(&state_path)?;
            let device = super::device()?;
            let base = SceneLlmModel::base(&card.backbone, &device)?;
            if base.config != card.model {
                return Err(PlannerError::Table {
                    path: state_path,
                    message: format!(
                        "its model config differs from the one {} describes",
                        card.backbone.name()
                    ),
                });
            }
            let fresh = ModelCard {
                lora: None,
                ..card.clone()
            };
            SceneLlmModel::on_base(base, fresh, 0, device)?
        } else {
            let tokenizer_path = dir.join("tokenizer.json");
            let tokenizer =
                Tokenizer::from_file(&tokenizer_path).map_err(|e| PlannerError::Tokenizer {
                    path: tokenizer_path,
                    message: e.to_string(),
                })?;
            SceneLlmModel::tiny(card.model.clone(), card.feature_dim, tokenizer, 0)?
        };
        if card.goal_dim > 0 {
            model.enable_goal_tokens(card.goal_dim, 0)?;
        }
        if let Some(cfg) = &card.lora {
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
            model.attach_lora(cfg.clone(), 0)?;
        }
        let mut maps = vec![(&mut model.proj, dir.join("projector.safetensors"))];
        if card.saves_llm() {
            maps.push((&mut model.llm, dir.join("llm.safetensors")));
        }
        if card.goal_dim > 0 {
            maps.push((&mut model.goal_map, dir.join("goal_projector.safetensors")));
        }
        let adapter_file = AdapterFiles::new(&dir.join(ADAPTER)).weights_file();
        if let Some(map) = model.lora.as_mut() {
            maps.push((map, adapter_file));
        }
        for (map, path) in maps {
            map.load(&path).map_err(|e| PlannerError::Table {
                message: format!("missing, truncated or mismatched weights: {e}"),
                path,
            })?;
        }
        model.card = card;
        Ok(model)
    }

    /// Write the weights (and a tiny model's tokenizer) into the checkpoint folder `at`:
    /// `llm.safetensors` where the card says it holds the LLM, `projector.safetensors`,
    /// `goal_projector.safetensors`, the adapter.
    pub(crate) fn save_weights(&self, at: &Path) -> Result<()> {
        if self.card.saves_llm() {
            self.llm.save(at.join("llm.safetensors"))?;
        }
        self.proj.save(at.join("projector.safetensors"))?;
        if let (Some(cfg), Some(map)) = (&self.card.lora, &self.lora) {
            let base = self.card.backbone.name();
            AdapterFiles::new(&at.join(ADAPTER)).write(cfg, Some(&base), map)?;
        }
        if self.goal.is_some() {
            self.goal_map.save(at.join("goal_projector.safetensors"))?;
        }
        // A pretrained base's tokenizer is the base's own.
        if !self.card.backbone.is_pretrained() {
            self.tokenizer
                .save(at.join("tokenizer.json"), false)
                .map_err(|e| PlannerError::Tokenizer {
                    path: at.join("tokenizer.json"),
                    message: e.to_string(),
                })?;
        }
        Ok(())
    }

    /// Put a fresh LoRA adapter (A drawn from `seed`, B zero) on the LLM; stage 2 then trains
    /// it instead of the LLM's weights. Kept if the same adapter is already on.
    pub fn attach_lora(&mut self, cfg: LoraConfig, seed: u64) -> Result<()> {
        if let (Some(on), Some(_)) = (&self.card.lora, &self.lora) {
            if *on == cfg {
                return Ok(());
            }
            return Err(PlannerError::Table {
                path: "state.json".into(),
                message: format!(
                    "the model already carries a LoRA adapter of rank {} on {:?}; start a new \
                     run for another",
                    on.rank, on.targets
                ),
            });
        }
        if self.card.full_finetune {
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
        self.card.lora = Some(cfg);
        Ok(())
    }

    /// Make a pretrained base's weights trainable (stage 2 without LoRA): read it again as
    /// variables. A no-op for `tiny`, whose weights always train in stage 2.
    pub fn fine_tune_whole(&mut self) -> Result<()> {
        if self.card.saves_llm() {
            return Ok(());
        }
        if self.card.lora.is_some() {
            return Err(PlannerError::Table {
                path: "state.json".into(),
                message: "the model carries a LoRA adapter; LoRA and full fine-tuning do not mix"
                    .into(),
            });
        }
        let base = SceneLlmModel::base(&self.card.backbone, &self.device)?;
        let card = ModelCard {
            full_finetune: true,
            ..self.card.clone()
        };
        let whole = SceneLlmModel::on_base(base, card, 0, self.device.clone())?;
        self.llama = whole.llama;
        self.llm = whole.llm;
        self.card.full_finetune = true;
        Ok(())
    }

    /// The same model for inference only: LoRA folded into the base weights.
    pub fn merged(mut self) -> Result<SceneLlmModel> {
        self.llama.merge_lora()?;
        self.lora = None;
        Ok(self)
    }

    /// Read the goal as goal tokens of width `dim` through a fresh projection drawn from
    /// `seed` (kept if the model already reads goal tokens of that width).
    pub fn enable_goal_tokens(&mut self, dim: usize, seed: u64) -> Result<()> {
        if self.goal.is_some() && self.card.goal_dim == dim {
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
            self.card.model.hidden_size,
        )?);
        seeded_init(&self.goal_map, seed ^ 0x6a09_e667_f3bc_c908, 0.02)?;
        self.card.goal_dim = dim;
        Ok(())
    }

    pub fn tokenizer(&self) -> &Tokenizer {
        &self.tokenizer
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    pub fn eos(&self) -> u32 {
        self.eos
    }

    pub fn card(&self) -> &ModelCard {
        &self.card
    }

    /// Record which "I saw" texts this model reads (saved with the next checkpoint).
    pub fn set_saw_format(&mut self, saw: crate::saw::SawFormat) {
        self.card.saw = saw;
    }

    /// Record whether its planning prompts hold the goal parser's sentence.
    pub fn set_goal_parse(&mut self, on: bool) {
        self.card.goal_parse = on;
    }

    /// Record how the 3D tokens this model reads are made (saved with the next checkpoint).
    pub fn set_token_recipe(&mut self, recipe: crate::tokens::TokenRecipe) {
        self.card.tokens = recipe;
    }

    /// The multimodal input, as (T, H): `[goal] goal tokens [/goal]` (when `goal` is not
    /// empty), `[3D] tokens [/3D]` (when `features` is not empty: rows of the card's feature
    /// width), then the embeddings of `text`.
    pub fn inputs(&self, goal: &[f32], features: &[f32], text: &[u32]) -> Result<Tensor> {
        let mut parts = Vec::new();
        if !goal.is_empty() {
            parts.push(self.goal_block(goal)?);
        }
        if !features.is_empty() {
            parts.push(self.scene_block(features)?);
        }
        parts.push(self.embed(text)?);
        Ok(Tensor::cat(&parts, 0)?)
    }

    /// Rows of [`SceneLlmModel::inputs`] before the text: the goal block and the 3D block.
    pub fn prefix_rows(&self, goal_len: usize, features_len: usize) -> usize {
        let block = |len: usize, dim: usize| if len == 0 { 0 } else { len / dim.max(1) + 2 };
        block(goal_len, self.card.goal_dim) + block(features_len, self.card.feature_dim)
    }

    /// `[3D] projected features [/3D]`, (N + 2, H); a partial row at the end is left out.
    pub fn scene_block(&self, features: &[f32]) -> Result<Tensor> {
        let dim = self.card.feature_dim;
        let rows = features.len() / dim;
        let f = Tensor::from_slice(&features[..rows * dim], (rows, dim), &self.device)?;
        self.projector.scene_block(&f)
    }

    /// `[goal] projected goal tokens [/goal]`, (N + 2, H).
    pub fn goal_block(&self, goal: &[f32]) -> Result<Tensor> {
        let (Some(projector), dim) = (&self.goal, self.card.goal_dim) else {
            return Err(PlannerError::Table {
                path: "state.json".into(),
                message: "this model reads the goal as words; it has no goal projection".into(),
            });
        };
        let rows = goal.len() / dim;
        let g = Tensor::from_slice(&goal[..rows * dim], (rows, dim), &self.device)?;
        projector.scene_block(&g)
    }

    /// Start the projection on the LLM's words ([`super::word_init`]): each class of `table`
    /// (the one the features were made with) onto the mean input embedding of its phrase as
    /// the "I saw" spells it (" butter knife"). Returns the fit's rank and worst relative error.
    pub fn align_projection_to_words(&mut self, table: &SemanticTable) -> Result<(usize, f64)> {
        let (dim, feature_dim, hidden) = (
            table.dim,
            self.card.feature_dim,
            self.card.model.hidden_size,
        );
        let mut targets = Vec::with_capacity(table.names.len() * hidden);
        for name in &table.names {
            let phrase = format!(" {}", class_phrase(name));
            let ids = vocab::encode(&self.tokenizer, &phrase)?;
            if ids.is_empty() {
                return Err(PlannerError::Tokenizer {
                    path: "<tokenizer>".into(),
                    message: format!("class {name}: {phrase:?} has no tokens"),
                });
            }
            targets.extend(self.embed(&ids)?.mean(0)?.to_vec1::<f32>()?);
        }
        let data = envs::sync::lock(self.proj.data());
        let var = |name: &str| {
            data.get(name).ok_or_else(|| PlannerError::Table {
                path: "<projection>".into(),
                message: format!("no variable {name}"),
            })
        };
        let fc1 = var("fc1.weight")?;
        let current = fc1.as_tensor().flatten_all()?.to_vec1::<f32>()?;
        let fit = word_init::fit(&table.vectors, &targets, dim, feature_dim, hidden, &current)?;
        fc1.set(&Tensor::from_vec(
            fit.fc1,
            (hidden, feature_dim),
            &self.device,
        )?)?;
        var("fc2.weight")?.set(&Tensor::from_vec(fit.fc2, (hidden, hidden), &self.device)?)?;
        for bias in ["fc1.bias", "fc2.bias"] {
            var(bias)?.set(&Tensor::zeros(hidden, DType::F32, &self.device)?)?;
        }
        Ok((fit.rank, fit.worst_relative_error))
    }

    /// Token embeddings, (T, H).
    pub fn embed(&self, ids: &[u32]) -> Result<Tensor> {
        let t = Tensor::new(ids, &self.device)?.unsqueeze(0)?;
        Ok(self.llama.embed_ids(&t)?.squeeze(0)?)
    }

    /// The variables a stage trains, by name: the projections, and in stage 2 the adapter
    /// (or the LLM where there is none).
    pub(crate) fn trainable(&self, stage_two: bool) -> Vec<(String, Var)> {
        let mut vars: Vec<(String, Var)> = Vec::new();
        let mut add = |prefix: &str, map: &VarMap| {
            let data = envs::sync::lock(map.data());
            vars.extend(
                data.iter()
                    .map(|(k, v)| (format!("{prefix}{k}"), v.clone())),
            );
        };
        add("projector.", &self.proj);
        add("goal.", &self.goal_map);
        if stage_two {
            match &self.lora {
                Some(adapter) => add("lora.", adapter),
                None => add("llm.", &self.llm),
            }
        }
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        vars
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
            let data = envs::sync::lock(map.data());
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
