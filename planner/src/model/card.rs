//! A checkpoint's model card: what the model is and how its inputs are made.

use serde::{Deserialize, Serialize};

use super::{LlamaConfig, LoraConfig};
use crate::backbone::Backbone;
use crate::tokens::TokenRecipe;

/// Everything inference needs of a checkpoint, apart from the schedule it was trained with
/// (`state.json` holds it at the top level, beside the step and the schedule:
/// [`crate::train::TrainState`]).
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

impl ModelCard {
    /// A new model's card: the paper's 3D tokens, plain "I saw" texts, the goal in words.
    pub(crate) fn fresh(model: LlamaConfig, feature_dim: usize, backbone: Backbone) -> Self {
        ModelCard {
            model,
            feature_dim,
            tokens: TokenRecipe::PAPER,
            goal_dim: 0,
            saw: crate::saw::SawFormat::Plain,
            goal_parse: false,
            backbone,
            lora: None,
            full_finetune: false,
        }
    }

    /// Whether the checkpoint holds the LLM's weights (`llm.safetensors`): the tiny backbone's
    /// always, a pretrained base's only when it was fine-tuned whole.
    pub fn saves_llm(&self) -> bool {
        !self.backbone.is_pretrained() || self.full_finetune
    }

    /// Sizes a model can be built from (checked before any allocation).
    pub fn validate(&self) -> std::result::Result<(), String> {
        self.model.validate().map_err(|m| format!("model: {m}"))?;
        for (field, v) in [
            ("feature_dim", self.feature_dim),
            ("goal_dim", self.goal_dim),
        ] {
            if v > 1 << 16 || (field == "feature_dim" && v == 0) {
                return Err(format!("{field} is {v}; it must be from 1 to 65536"));
            }
        }
        Ok(())
    }
}
