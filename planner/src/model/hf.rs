//! Hugging Face Llama checkpoints (`config.json`, `model.safetensors` or shards listed in
//! `model.safetensors.index.json`, `tokenizer.json`): Llama-2-7b for users with a GPU, and any
//! smaller Llama-architecture model. Weight names are already the decoder's; RoPE is NeoX halves.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use serde::Deserialize;
use tokenizers::Tokenizer;

use super::llama::{Llama, LlamaConfig};
use crate::error::{PlannerError, Result};

fn bad(path: &Path, message: impl Into<String>) -> PlannerError {
    PlannerError::Table {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// The fields of `config.json` the decoder needs.
#[derive(Deserialize)]
struct HfConfig {
    model_type: Option<String>,
    vocab_size: usize,
    hidden_size: usize,
    intermediate_size: usize,
    num_hidden_layers: usize,
    num_attention_heads: usize,
    num_key_value_heads: Option<usize>,
    #[serde(default = "default_theta")]
    rope_theta: f32,
    #[serde(default = "default_eps")]
    rms_norm_eps: f64,
    #[serde(default = "default_positions")]
    max_position_embeddings: usize,
    #[serde(default)]
    tie_word_embeddings: bool,
    eos_token_id: Option<serde_json::Value>,
}

fn default_theta() -> f32 {
    10_000.0
}
fn default_eps() -> f64 {
    1e-6
}
fn default_positions() -> usize {
    4096
}

/// A loaded checkpoint.
pub struct HfModel {
    pub config: LlamaConfig,
    pub llama: Llama,
    pub tokenizer: Tokenizer,
    /// The end-of-sequence token, checked to exist in the tokenizer.
    pub eos: u32,
}

/// Parse `dir/config.json` into the decoder's config; refuses other architectures.
pub fn config(dir: &Path) -> Result<(LlamaConfig, Option<u32>)> {
    let path = dir.join("config.json");
    let text = std::fs::read_to_string(&path).map_err(|source| PlannerError::Io {
        path: path.clone(),
        source,
    })?;
    let c: HfConfig =
        serde_json::from_str(&text).map_err(|e| bad(&path, format!("not a Llama config: {e}")))?;
    match c.model_type.as_deref() {
        Some("llama") => {}
        other => {
            return Err(bad(
                &path,
                format!("model_type is {other:?}; only \"llama\" checkpoints load"),
            ))
        }
    }
    let kv = c.num_key_value_heads.unwrap_or(c.num_attention_heads);
    if c.num_attention_heads == 0
        || !c.hidden_size.is_multiple_of(c.num_attention_heads)
        || kv == 0
        || !c.num_attention_heads.is_multiple_of(kv)
    {
        return Err(bad(
            &path,
            format!(
                "{} heads, {kv} key/value heads and hidden size {} do not divide",
                c.num_attention_heads, c.hidden_size
            ),
        ));
    }
    // `eos_token_id` is a number or a list of numbers; the first one ends generation.
    let eos = match &c.eos_token_id {
        Some(serde_json::Value::Number(n)) => n.as_u64().map(|n| n as u32),
        Some(serde_json::Value::Array(a)) => a.first().and_then(|n| n.as_u64()).map(|n| n as u32),
        _ => None,
    };
    let config = LlamaConfig {
        vocab_size: c.vocab_size,
        hidden_size: c.hidden_size,
        intermediate_size: c.intermediate_size,
        num_layers: c.num_hidden_layers,
        num_heads: c.num_attention_heads,
        num_kv_heads: kv,
        rope_theta: c.rope_theta,
        rms_norm_eps: c.rms_norm_eps,
        max_position: c.max_position_embeddings,
        tie_embeddings: c.tie_word_embeddings,
        rope_interleaved: false,
    };
    config.validate().map_err(|m| bad(&path, m))?;
    Ok((config, eos))
}

/// The safetensors files of a checkpoint: the shards the index names, else `model.safetensors`.
fn weight_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let index = dir.join("model.safetensors.index.json");
    if index.exists() {
        let text = std::fs::read_to_string(&index).map_err(|source| PlannerError::Io {
            path: index.clone(),
            source,
        })?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(&index, e.to_string()))?;
        let map = v
            .get("weight_map")
            .and_then(|m| m.as_object())
            .ok_or_else(|| bad(&index, "no weight_map object"))?;
        let files: BTreeSet<&str> = map.values().filter_map(|f| f.as_str()).collect();
        // A shard is a plain file name beside the index: `../x` or `/etc/x` is refused.
        if let Some(f) = files.iter().find(|f| {
            let p = Path::new(f);
            p.components().count() != 1
                || !matches!(p.components().next(), Some(std::path::Component::Normal(_)))
        }) {
            return Err(bad(
                &index,
                format!("shard {f:?} is not a file name in {}", dir.display()),
            ));
        }
        return Ok(files.into_iter().map(|f| dir.join(f)).collect());
    }
    let single = dir.join("model.safetensors");
    if single.exists() {
        return Ok(vec![single]);
    }
    Err(bad(
        dir,
        "neither model.safetensors nor model.safetensors.index.json is here",
    ))
}

/// A checkpoint's config, weight tensors (Hugging Face names), tokenizer and end token.
pub struct Parts {
    pub config: LlamaConfig,
    pub tensors: HashMap<String, Tensor>,
    pub tokenizer: Tokenizer,
    pub eos: u32,
}

/// The files a checkpoint is made of: `config.json`, the weight files, `tokenizer.json`.
pub fn files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files = vec![dir.join("config.json")];
    files.extend(weight_files(dir)?);
    files.push(dir.join("tokenizer.json"));
    Ok(files)
}

/// Load config, weights (as `dtype` on `device`) and tokenizer from a checkpoint folder.
pub fn load(dir: &Path, dtype: DType, device: &Device) -> Result<HfModel> {
    let parts = parts(dir, device)?;
    let vb = VarBuilder::from_tensors(parts.tensors, dtype, device);
    let llama = Llama::load(vb, &parts.config)
        .map_err(|e| bad(dir, format!("weights do not fit config.json: {e}")))?;
    Ok(HfModel {
        config: parts.config,
        llama,
        tokenizer: parts.tokenizer,
        eos: parts.eos,
    })
}

/// Read a checkpoint folder's parts, checked against each other.
pub fn parts(dir: &Path, device: &Device) -> Result<Parts> {
    let (config, eos) = config(dir)?;
    let mut tensors: HashMap<String, Tensor> = HashMap::new();
    for file in weight_files(dir)? {
        let part = candle_core::safetensors::load(&file, device)
            .map_err(|e| bad(&file, format!("unreadable or truncated safetensors: {e}")))?;
        tensors.extend(part);
    }
    let tok_path = dir.join("tokenizer.json");
    let tokenizer = Tokenizer::from_file(&tok_path).map_err(|e| PlannerError::Tokenizer {
        path: tok_path.clone(),
        message: e.to_string(),
    })?;
    let eos = eos
        .filter(|&id| tokenizer.id_to_token(id).is_some())
        .or_else(|| {
            ["</s>", "<|endoftext|>", "<|im_end|>", "<eos>"]
                .iter()
                .find_map(|t| tokenizer.token_to_id(t))
        })
        .ok_or_else(|| PlannerError::Tokenizer {
            path: tok_path.clone(),
            message: "no end-of-sequence token (config eos_token_id, </s>, <|endoftext|>)".into(),
        })?;
    if tokenizer.get_vocab_size(true) > config.vocab_size {
        return Err(PlannerError::Tokenizer {
            path: tok_path,
            message: format!(
                "{} tokens, but the model's vocabulary holds {}",
                tokenizer.get_vocab_size(true),
                config.vocab_size
            ),
        });
    }
    Ok(Parts {
        config,
        tensors,
        tokenizer,
        eos,
    })
}
