//! LoRA (Hu et al., 2021) on the decoder's projections, in PEFT's format.
//!
//! A projection y = x·Wᵀ gains y += s·(x·Aᵀ)·Bᵀ with A (r × in), B (out × r) and s = α / r
//! (α / √r with rsLoRA). The base weights stay as loaded (not variables), so an optimiser over
//! the adapter's `VarMap` trains A and B only. PEFT initialises B to zero, so a fresh adapter
//! leaves the model's output unchanged.
//!
//! On disk an adapter is PEFT's pair: `adapter_config.json` (`peft_type: "LORA"`, `r`,
//! `lora_alpha`, `target_modules`, …) and `adapter_model.safetensors` with PEFT's names,
//! `base_model.model.model.layers.N.self_attn.q_proj.lora_A.weight` (and `lora_B`), so an
//! adapter trained with PyTorch/PEFT loads here and one trained here loads in PEFT.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::quantized::{GgmlDType, QMatMul, QTensor};
use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{Init, Linear, VarBuilder, VarMap};
use serde::{Deserialize, Serialize};

use crate::error::{PlannerError, Result};

/// The projections an adapter can sit on, by their Hugging Face / PEFT module names.
pub const TARGETS: [&str; 7] = [
    "q_proj",
    "k_proj",
    "v_proj",
    "o_proj",
    "gate_proj",
    "up_proj",
    "down_proj",
];

/// Rank, scale and targets of an adapter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LoraConfig {
    pub rank: usize,
    pub alpha: f64,
    /// Module names from [`TARGETS`].
    pub targets: Vec<String>,
    /// rsLoRA's scale α / √r instead of α / r.
    pub rslora: bool,
}

impl LoraConfig {
    pub fn scale(&self) -> f64 {
        if self.rslora {
            self.alpha / (self.rank as f64).sqrt()
        } else {
            self.alpha / self.rank as f64
        }
    }

    pub fn targets(&self, module: &str) -> bool {
        self.targets.iter().any(|t| t == module)
    }

    /// Rank positive and every target a known projection.
    pub fn check(&self, path: &Path) -> Result<()> {
        if self.rank == 0 || !self.alpha.is_finite() {
            return Err(bad(
                path,
                format!(
                    "rank {} and alpha {} must be positive",
                    self.rank, self.alpha
                ),
            ));
        }
        if self.targets.is_empty() {
            return Err(bad(path, "target_modules is empty"));
        }
        for t in &self.targets {
            if !TARGETS.contains(&t.as_str()) {
                return Err(bad(
                    path,
                    format!("target module {t:?} is not one of {TARGETS:?}"),
                ));
            }
        }
        Ok(())
    }
}

fn bad(path: &Path, message: impl Into<String>) -> PlannerError {
    PlannerError::Table {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// PEFT's name of a LoRA matrix (`which` is `"lora_A"` or `"lora_B"`).
pub fn peft_name(layer: usize, module: &str, which: &str) -> String {
    let group = if ["gate_proj", "up_proj", "down_proj"].contains(&module) {
        "mlp"
    } else {
        "self_attn"
    };
    format!("base_model.model.model.layers.{layer}.{group}.{module}.{which}.weight")
}

/// One adapted projection's A, B and scale.
#[derive(Clone, Debug)]
pub struct Adapter {
    pub a: Tensor,
    pub b: Tensor,
    pub scale: f64,
}

impl Adapter {
    /// A and B for a projection of `in_dim → out_dim` from `vb` (PEFT's names): when `vb` is a
    /// fresh `VarMap`'s, A is Kaiming-uniform and B zero, as PEFT initialises them.
    pub fn new(
        vb: &VarBuilder,
        layer: usize,
        module: &str,
        in_dim: usize,
        out_dim: usize,
        cfg: &LoraConfig,
    ) -> Result<Adapter> {
        let bound = 1.0 / (in_dim as f64).sqrt();
        let a = vb.get_with_hints(
            (cfg.rank, in_dim),
            &peft_name(layer, module, "lora_A"),
            Init::Uniform {
                lo: -bound,
                up: bound,
            },
        )?;
        let b = vb.get_with_hints(
            (out_dim, cfg.rank),
            &peft_name(layer, module, "lora_B"),
            Init::Const(0.0),
        )?;
        Ok(Adapter {
            a,
            b,
            scale: cfg.scale(),
        })
    }

    /// s·B·A, the update merging adds to the base weight (out × in).
    pub fn delta(&self) -> Result<Tensor> {
        Ok((self.b.matmul(&self.a)? * self.scale)?)
    }
}

/// A projection, with or without an adapter.
#[derive(Clone, Debug)]
pub struct Proj {
    pub base: Linear,
    pub lora: Option<Adapter>,
    /// A quantised copy of the (merged) base weight for short passes ([`few_rows`]): decoding reads every
    /// weight once per token, so fewer bytes per weight is what makes it fast.
    pub quantized: Option<QMatMul>,
}

/// Rows a pass may have and still run on the quantised copies: candle's quantised matmul reads
/// each weight once per 16 rows, so a pass this short (a token, or a speculative guess) costs
/// about one token's; longer prompts run faster on the f32 weights.
pub(crate) const QUANTISED_ROWS: usize = 16;

/// Whether `x` has at most [`QUANTISED_ROWS`] rows (tokens of all its sequences).
pub(crate) fn few_rows(x: &Tensor) -> bool {
    x.dims().iter().rev().skip(1).product::<usize>() <= QUANTISED_ROWS
}

impl Proj {
    pub fn plain(base: Linear) -> Proj {
        Proj {
            base,
            lora: None,
            quantized: None,
        }
    }

    /// Fold the adapter into the base weight (for inference: one matmul again).
    pub fn merge(&mut self) -> Result<()> {
        if let Some(adapter) = self.lora.take() {
            let w =
                (self.base.weight() + adapter.delta()?.to_dtype(self.base.weight().dtype())?)?;
            self.base = Linear::new(w, None);
            self.quantized = None;
        }
        Ok(())
    }

    /// Keep a `dtype` copy of the base weight for decoding (`None`: decode in f32 too).
    pub fn quantize(&mut self, dtype: Option<GgmlDType>) -> Result<()> {
        self.quantized = match dtype {
            None => None,
            Some(d) => Some(QMatMul::from_qtensor(QTensor::quantize(
                self.base.weight(),
                d,
            )?)?),
        };
        Ok(())
    }
}

impl Module for Proj {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        if let (Some(q), None) = (&self.quantized, &self.lora) {
            if few_rows(x) {
                return q.forward(&x.contiguous()?);
            }
        }
        let y = self.base.forward(x)?;
        match &self.lora {
            None => Ok(y),
            Some(l) => {
                let low = x.broadcast_matmul(&l.a.t()?)?;
                y + (low.broadcast_matmul(&l.b.t()?)? * l.scale)?
            }
        }
    }
}

/// `adapter_config.json` as PEFT writes it (the fields this loader reads and writes).
#[derive(Debug, Serialize, Deserialize)]
struct PeftConfig {
    peft_type: String,
    #[serde(default)]
    task_type: Option<String>,
    r: usize,
    lora_alpha: f64,
    target_modules: TargetModules,
    #[serde(default)]
    lora_dropout: f64,
    #[serde(default = "none_bias")]
    bias: String,
    #[serde(default)]
    fan_in_fan_out: bool,
    #[serde(default)]
    use_rslora: bool,
    #[serde(default)]
    base_model_name_or_path: Option<String>,
    #[serde(default)]
    inference_mode: bool,
}

fn none_bias() -> String {
    "none".into()
}

/// PEFT accepts a list of module names or one regular expression; only lists are read here.
#[derive(Debug, Serialize, Deserialize)]
#[serde(untagged)]
enum TargetModules {
    List(Vec<String>),
    Pattern(String),
}

/// An adapter folder: `adapter_config.json` and `adapter_model.safetensors`.
pub struct AdapterFiles {
    pub dir: PathBuf,
}

impl AdapterFiles {
    pub fn new(dir: &Path) -> AdapterFiles {
        AdapterFiles {
            dir: dir.to_path_buf(),
        }
    }

    fn config_path(&self) -> PathBuf {
        self.dir.join("adapter_config.json")
    }

    /// `adapter_model.safetensors`, the file errors about the tensors name.
    pub fn weights_file(&self) -> PathBuf {
        self.dir.join("adapter_model.safetensors")
    }

    /// Write the adapter's config and its A/B tensors (from `vars`, which hold PEFT's names).
    pub fn write(&self, cfg: &LoraConfig, base: Option<&str>, vars: &VarMap) -> Result<()> {
        std::fs::create_dir_all(&self.dir).map_err(|source| PlannerError::Io {
            path: self.dir.clone(),
            source,
        })?;
        let peft = PeftConfig {
            peft_type: "LORA".into(),
            task_type: Some("CAUSAL_LM".into()),
            r: cfg.rank,
            lora_alpha: cfg.alpha,
            target_modules: TargetModules::List(cfg.targets.clone()),
            lora_dropout: 0.0,
            bias: "none".into(),
            fan_in_fan_out: false,
            use_rslora: cfg.rslora,
            base_model_name_or_path: base.map(String::from),
            inference_mode: true,
        };
        let text = serde_json::to_string_pretty(&peft)
            .map_err(|e| bad(&self.config_path(), e.to_string()))?;
        envs::files::write_atomic(&self.config_path(), text.as_bytes()).map_err(|source| {
            PlannerError::Io {
                path: self.config_path(),
                source,
            }
        })?;
        let tensors: HashMap<String, Tensor> = vars
            .data()
            .lock()
            .map_err(|_| bad(&self.weights_file(), "the adapter's variables are poisoned"))?
            .iter()
            .filter(|(k, _)| k.contains(".lora_A.") || k.contains(".lora_B."))
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect();
        let tmp = self.weights_file().with_extension("safetensors.tmp");
        candle_core::safetensors::save(&tensors, &tmp)?;
        std::fs::rename(&tmp, self.weights_file()).map_err(|source| PlannerError::Io {
            path: self.weights_file(),
            source,
        })?;
        Ok(())
    }

    /// Read the config and check that it is a LoRA adapter this decoder can run.
    pub fn config(&self) -> Result<LoraConfig> {
        let path = self.config_path();
        let text = std::fs::read_to_string(&path).map_err(|source| PlannerError::Io {
            path: path.clone(),
            source,
        })?;
        let p: PeftConfig = serde_json::from_str(&text)
            .map_err(|e| bad(&path, format!("not a PEFT adapter config: {e}")))?;
        if p.peft_type != "LORA" {
            return Err(bad(
                &path,
                format!("peft_type is {:?}, not \"LORA\"", p.peft_type),
            ));
        }
        if p.fan_in_fan_out {
            return Err(bad(
                &path,
                "fan_in_fan_out adapters (GPT-2 Conv1D) are not Llama's",
            ));
        }
        if p.bias != "none" {
            return Err(bad(
                &path,
                format!("bias {:?}: only \"none\" is supported", p.bias),
            ));
        }
        let targets = match p.target_modules {
            TargetModules::List(v) => v,
            TargetModules::Pattern(re) => {
                return Err(bad(
                    &path,
                    format!("target_modules is the pattern {re:?}; list the modules instead"),
                ))
            }
        };
        let cfg = LoraConfig {
            rank: p.r,
            alpha: p.lora_alpha,
            targets,
            rslora: p.use_rslora,
        };
        cfg.check(&path)?;
        Ok(cfg)
    }

    /// The adapter's tensors as a `VarBuilder`; the loader checks each name and shape.
    pub fn weights(&self, dtype: DType, device: &Device) -> Result<VarBuilder<'static>> {
        let path = self.weights_file();
        if !path.exists() {
            return Err(bad(
                &path,
                "missing (an adapter folder holds adapter_model.safetensors)",
            ));
        }
        Ok(VarBuilder::from_tensors(
            candle_core::safetensors::load(&path, device)?,
            dtype,
            device,
        ))
    }
}
