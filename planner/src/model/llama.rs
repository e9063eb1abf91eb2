//! A Llama decoder (RMSNorm, rotary position embedding, grouped-query attention, SwiGLU) that
//! takes input embeddings, returns logits for every position, keeps a KV cache, and — with
//! [`Ops::Differentiable`] — propagates gradients end to end.
//!
//! Paper: Touvron et al., "LLaMA" (2023); reference: huggingface/transformers `modeling_llama.py`.
//! Weight names follow Hugging Face (`model.layers.N.self_attn.q_proj.weight`, …).

use candle_core::quantized::{GgmlDType, QMatMul, QTensor};
use candle_core::{DType, Device, Module, Tensor, D};
use candle_nn::{embedding, linear_no_bias, Embedding, Linear, VarBuilder};
use serde::{Deserialize, Serialize};

use std::path::Path;

use super::lora::{self, Adapter, LoraConfig, Proj};
use super::rows::{LayerRows, RowCache, RowDecoder, Side, Weight};
use crate::error::Result;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LlamaConfig {
    pub vocab_size: usize,
    pub hidden_size: usize,
    pub intermediate_size: usize,
    pub num_layers: usize,
    pub num_heads: usize,
    pub num_kv_heads: usize,
    pub rope_theta: f32,
    pub rms_norm_eps: f64,
    pub max_position: usize,
    /// The output projection is the embedding matrix (SmolLM2).
    pub tie_embeddings: bool,
    /// GGUF-derived Q/K rows want interleaved RoPE; Hugging Face weights want NeoX halves.
    pub rope_interleaved: bool,
}

impl LlamaConfig {
    /// The small model trained here from scratch (the embedded default).
    pub fn tiny(vocab_size: usize) -> LlamaConfig {
        LlamaConfig {
            vocab_size,
            hidden_size: 256,
            intermediate_size: 688,
            num_layers: 4,
            num_heads: 8,
            num_kv_heads: 4,
            rope_theta: 10_000.0,
            rms_norm_eps: 1e-5,
            max_position: 2048,
            tie_embeddings: true,
            rope_interleaved: false,
        }
    }

    pub fn head_dim(&self) -> usize {
        self.hidden_size / self.num_heads.max(1)
    }

    /// Refuse a config that would divide by zero or ask for more memory than any machine
    /// has, before anything is allocated: the error names the field. Bounds are far beyond
    /// Llama-2-70B (hidden 8192, 80 layers, 32k vocabulary).
    pub fn validate(&self) -> std::result::Result<(), String> {
        let sizes = [
            ("vocab_size", self.vocab_size, 1 << 21),
            ("hidden_size", self.hidden_size, 1 << 16),
            ("intermediate_size", self.intermediate_size, 1 << 18),
            ("num_layers", self.num_layers, 1 << 10),
            ("num_heads", self.num_heads, 1 << 10),
            ("num_kv_heads", self.num_kv_heads, 1 << 10),
            ("max_position", self.max_position, 1 << 20),
        ];
        for (field, v, max) in sizes {
            if v == 0 || v > max {
                return Err(format!("{field} is {v}; it must be from 1 to {max}"));
            }
        }
        if !self.hidden_size.is_multiple_of(self.num_heads) || !self.head_dim().is_multiple_of(2) {
            return Err(format!(
                "hidden_size {} does not split into {} heads of an even width (RoPE)",
                self.hidden_size, self.num_heads
            ));
        }
        if !self.num_heads.is_multiple_of(self.num_kv_heads) {
            return Err(format!(
                "num_heads {} is not a multiple of num_kv_heads {}",
                self.num_heads, self.num_kv_heads
            ));
        }
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if !positive(f64::from(self.rope_theta)) || !positive(self.rms_norm_eps) {
            return Err(format!(
                "rope_theta {} and rms_norm_eps {} must be positive numbers",
                self.rope_theta, self.rms_norm_eps
            ));
        }
        // The RoPE table is max_position × head_dim; the weights about 12·layers·hidden².
        let weights = (self.num_layers as u128)
            * (4 * self.hidden_size as u128 * self.hidden_size as u128
                + 3 * self.hidden_size as u128 * self.intermediate_size as u128)
            + 2 * self.vocab_size as u128 * self.hidden_size as u128;
        let rope = self.max_position as u128 * self.head_dim() as u128;
        if weights > 1 << 37 || rope > 1 << 30 {
            return Err(format!(
                "{weights} weights and a RoPE table of {rope} values: more than this program \
                 loads"
            ));
        }
        Ok(())
    }
}

/// Fused ops for inference, or the slower ones that keep the graph differentiable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ops {
    Fused,
    Differentiable,
}

/// Per-layer keys and values of the positions seen so far: the graph's tensors, or a
/// [`RowDecoder`]'s rows.
#[derive(Clone, Debug, Default)]
pub struct Cache {
    kv: Vec<Option<(Tensor, Tensor)>>,
    pub rows: RowCache,
}

impl Cache {
    pub fn clear(&mut self) {
        self.kv.clear();
        self.rows = RowCache::default();
    }

    /// Positions held.
    pub fn len(&self) -> usize {
        self.kv
            .first()
            .and_then(|kv| kv.as_ref())
            .map_or(self.rows.len(), |(k, _)| k.dims()[2])
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Forget every position from `len` on (a speculative pass's rejected guesses).
    pub fn truncate(&mut self, len: usize) -> Result<()> {
        for (k, v) in self.kv.iter_mut().flatten() {
            if k.dims()[2] > len {
                *k = k.narrow(2, 0, len)?;
                *v = v.narrow(2, 0, len)?;
            }
        }
        self.rows.truncate(len);
        Ok(())
    }
}

struct Block {
    attn_norm: Tensor,
    q: Proj,
    k: Proj,
    v: Proj,
    o: Proj,
    ffn_norm: Tensor,
    gate: Proj,
    up: Proj,
    down: Proj,
    /// For decoding: q, k and v quantised as one matrix, and gate and up as another (fewer,
    /// larger matmuls per token; [`Llama::quantize_decoding`]).
    qkv: Option<QMatMul>,
    gate_up: Option<QMatMul>,
}

impl Block {
    /// The projections by their Hugging Face names, in [`lora::TARGETS`] order.
    fn projections_mut(&mut self) -> [(&'static str, &mut Proj); 7] {
        [
            ("q_proj", &mut self.q),
            ("k_proj", &mut self.k),
            ("v_proj", &mut self.v),
            ("o_proj", &mut self.o),
            ("gate_proj", &mut self.gate),
            ("up_proj", &mut self.up),
            ("down_proj", &mut self.down),
        ]
    }
}

pub struct Llama {
    cfg: LlamaConfig,
    embed: Embedding,
    blocks: Vec<Block>,
    norm: Tensor,
    lm_head: Option<Linear>,
    /// The output head quantised for one-row inputs ([`Llama::quantize_decoding`]).
    head_quantized: Option<QMatMul>,
    cos: Tensor,
    sin: Tensor,
}

impl Llama {
    pub fn load(vb: VarBuilder, cfg: &LlamaConfig) -> Result<Llama> {
        let m = vb.pp("model");
        let (h, kv) = (cfg.hidden_size, cfg.num_kv_heads * cfg.head_dim());
        let embed = embedding(cfg.vocab_size, h, m.pp("embed_tokens"))?;
        let mut blocks = Vec::with_capacity(cfg.num_layers);
        for i in 0..cfg.num_layers {
            let b = m.pp(format!("layers.{i}"));
            let (a, f) = (b.pp("self_attn"), b.pp("mlp"));
            blocks.push(Block {
                attn_norm: b.pp("input_layernorm").get_with_hints(
                    h,
                    "weight",
                    candle_nn::Init::Const(1.0),
                )?,
                q: Proj::plain(linear_no_bias(h, h, a.pp("q_proj"))?),
                k: Proj::plain(linear_no_bias(h, kv, a.pp("k_proj"))?),
                v: Proj::plain(linear_no_bias(h, kv, a.pp("v_proj"))?),
                o: Proj::plain(linear_no_bias(h, h, a.pp("o_proj"))?),
                ffn_norm: b.pp("post_attention_layernorm").get_with_hints(
                    h,
                    "weight",
                    candle_nn::Init::Const(1.0),
                )?,
                gate: Proj::plain(linear_no_bias(h, cfg.intermediate_size, f.pp("gate_proj"))?),
                up: Proj::plain(linear_no_bias(h, cfg.intermediate_size, f.pp("up_proj"))?),
                down: Proj::plain(linear_no_bias(cfg.intermediate_size, h, f.pp("down_proj"))?),
                qkv: None,
                gate_up: None,
            });
        }
        let norm = m
            .pp("norm")
            .get_with_hints(h, "weight", candle_nn::Init::Const(1.0))?;
        let lm_head = if cfg.tie_embeddings {
            None
        } else {
            Some(linear_no_bias(h, cfg.vocab_size, vb.pp("lm_head"))?)
        };
        let (cos, sin) = rope_tables(cfg, vb.dtype(), vb.device())?;
        Ok(Llama {
            cfg: cfg.clone(),
            embed,
            blocks,
            norm,
            lm_head,
            head_quantized: None,
            cos,
            sin,
        })
    }

    pub fn config(&self) -> &LlamaConfig {
        &self.cfg
    }

    /// Put a LoRA adapter on every targeted projection of every layer, its A and B from `vb`
    /// (a fresh `VarMap`'s to train one, an adapter file's to run one); `source` names where
    /// they come from in errors.
    pub fn attach_lora(&mut self, cfg: &LoraConfig, vb: &VarBuilder, source: &Path) -> Result<()> {
        cfg.check(source)?;
        for (layer, blk) in self.blocks.iter_mut().enumerate() {
            // Decoding's fused copies would bypass the adapter.
            (blk.qkv, blk.gate_up) = (None, None);
            for (module, proj) in blk.projections_mut() {
                if !cfg.targets(module) {
                    continue;
                }
                let (out_dim, in_dim) = proj.base.weight().dims2()?;
                let adapter =
                    Adapter::new(vb, layer, module, in_dim, out_dim, cfg).map_err(|e| {
                        crate::PlannerError::Table {
                            path: source.to_path_buf(),
                            message: format!("{}: {e}", lora::peft_name(layer, module, "lora_A/B")),
                        }
                    })?;
                proj.lora = Some(adapter);
            }
        }
        Ok(())
    }

    /// Fold every adapter into its base weight (inference runs one matmul per projection).
    pub fn merge_lora(&mut self) -> Result<()> {
        for blk in &mut self.blocks {
            // Quantised copies were of the weights before merging.
            (blk.qkv, blk.gate_up) = (None, None);
            for (_, proj) in blk.projections_mut() {
                proj.merge()?;
            }
        }
        Ok(())
    }

    /// How many projections carry an adapter.
    pub fn adapted(&self) -> usize {
        self.blocks
            .iter()
            .map(|b| {
                [&b.q, &b.k, &b.v, &b.o, &b.gate, &b.up, &b.down]
                    .iter()
                    .filter(|p| p.lora.is_some())
                    .count()
            })
            .sum()
    }

    /// Token ids (B, T) → embeddings (B, T, H).
    pub fn embed_ids(&self, ids: &Tensor) -> Result<Tensor> {
        Ok(self.embed.forward(ids)?)
    }

    /// Embeddings (B, T, H) at positions `index_pos..` → logits (B, T, V) for every position.
    /// With a cache, keys and values are appended (and replaced when `index_pos` is 0).
    pub fn forward_embeds(
        &self,
        x: &Tensor,
        index_pos: usize,
        cache: Option<&mut Cache>,
        ops: Ops,
    ) -> Result<Tensor> {
        self.logits(&self.forward_hidden(x, index_pos, cache, ops)?)
    }

    /// Decode with `dtype` copies of every projection and of the output head (prefill keeps
    /// f32: candle's f32 matmul is faster than its quantised one on many rows). LoRA must be
    /// merged first; `None` drops the copies.
    pub fn quantize_decoding(&mut self, dtype: Option<GgmlDType>) -> Result<()> {
        if self.adapted() > 0 {
            return Err(crate::PlannerError::Table {
                path: "<model>".into(),
                message: "merge the LoRA adapter before quantising for decoding".into(),
            });
        }
        let inner = self.cfg.hidden_size;
        if let Some(d) = dtype {
            if !inner.is_multiple_of(d.block_size())
                || !self.cfg.intermediate_size.is_multiple_of(d.block_size())
            {
                return Err(crate::PlannerError::Table {
                    path: "<model>".into(),
                    message: format!(
                        "{d:?} packs {} weights a block; hidden size {inner} and FFN size {} \
                         must be multiples of it",
                        d.block_size(),
                        self.cfg.intermediate_size
                    ),
                });
            }
        }
        let fused = |parts: &[&Proj]| -> Result<Option<QMatMul>> {
            let Some(d) = dtype else { return Ok(None) };
            let rows: Vec<&Tensor> = parts.iter().map(|p| p.base.weight()).collect();
            let w = Tensor::cat(&rows, 0)?;
            Ok(Some(QMatMul::from_qtensor(QTensor::quantize(&w, d)?)?))
        };
        for blk in &mut self.blocks {
            blk.qkv = fused(&[&blk.q, &blk.k, &blk.v])?;
            blk.gate_up = fused(&[&blk.gate, &blk.up])?;
            for (module, proj) in blk.projections_mut() {
                // The fused matrices serve the others; o and down stay apart.
                let alone = matches!(module, "o_proj" | "down_proj");
                proj.quantize(dtype.filter(|_| alone))?;
            }
        }
        let head = match &self.lm_head {
            Some(h) => h.weight().clone(),
            None => self.embed.embeddings().clone(),
        };
        self.head_quantized = match dtype {
            None => None,
            Some(d) => Some(QMatMul::from_qtensor(QTensor::quantize(&head, d)?)?),
        };
        Ok(())
    }

    /// The weights as plain f32 rows for [`RowDecoder`]. An adapter that is not merged is
    /// merged into the f32 rows and also kept beside the base rows, for
    /// [`RowFormat::Q4_1`](super::RowFormat::Q4_1) to quantise the base alone.
    pub fn row_decoder(&self) -> Result<RowDecoder> {
        let rows = |t: &Tensor| -> Result<Vec<f32>> {
            Ok(t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?)
        };
        let stacked = |parts: &[&Proj]| -> Result<Weight> {
            let base: Vec<&Tensor> = parts.iter().map(|p| p.base.weight()).collect();
            let (mut merged, mut sides) = (Vec::new(), Vec::new());
            let mut offset = 0;
            for p in parts {
                let w = p.base.weight();
                merged.push(match &p.lora {
                    // The sum `Proj::merge` forms, so that merged rows are the same bits.
                    Some(adapter) => {
                        sides.push(Side {
                            offset,
                            a: rows(&adapter.a)?,
                            b: rows(&adapter.b)?,
                            rank: adapter.a.dim(0)?,
                            scale: adapter.scale as f32,
                        });
                        (w + adapter.delta()?.to_dtype(w.dtype())?)?
                    }
                    None => w.clone(),
                });
                offset += w.dim(0)?;
            }
            let merged = Tensor::cat(&merged, 0)?;
            if sides.is_empty() {
                return Weight::new(&merged);
            }
            Weight::adapted(&merged, &Tensor::cat(&base, 0)?, sides)
        };
        let layers = self
            .blocks
            .iter()
            .map(|b| {
                Ok(LayerRows {
                    attn_norm: rows(&b.attn_norm)?,
                    qkv: stacked(&[&b.q, &b.k, &b.v])?,
                    o: stacked(&[&b.o])?,
                    ffn_norm: rows(&b.ffn_norm)?,
                    gate_up: stacked(&[&b.gate, &b.up])?,
                    down: stacked(&[&b.down])?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(RowDecoder::from_parts(
            self.cfg.clone(),
            rows(self.embed.embeddings())?,
            layers,
            rows(&self.norm)?,
            self.lm_head
                .as_ref()
                .map(|h| rows(h.weight()))
                .transpose()?,
            (rows(&self.cos)?, rows(&self.sin)?),
        ))
    }

    /// Final hidden states (…, H) → logits (…, V): the output head, or the tied embeddings.
    pub fn logits(&self, hidden: &Tensor) -> Result<Tensor> {
        if let Some(q) = &self.head_quantized {
            if lora::few_rows(hidden) {
                return Ok(q.forward(&hidden.contiguous()?)?);
            }
        }
        Ok(match &self.lm_head {
            Some(head) => head.forward(hidden)?,
            None => hidden.broadcast_matmul(&self.embed.embeddings().t()?)?,
        })
    }

    /// [`Llama::forward_embeds`] up to the final norm: (B, T, H). Training scores only the
    /// answer positions, so it applies the head (V = 49,152 for SmolLM2) to those rows alone.
    pub fn forward_hidden(
        &self,
        x: &Tensor,
        index_pos: usize,
        mut cache: Option<&mut Cache>,
        ops: Ops,
    ) -> Result<Tensor> {
        let (b, t, _) = x.dims3()?;
        if index_pos + t > self.cfg.max_position {
            return Err(crate::PlannerError::Table {
                path: "<prompt>".into(),
                message: format!(
                    "{} positions exceed the model's context of {}",
                    index_pos + t,
                    self.cfg.max_position
                ),
            });
        }
        if let Some(c) = cache.as_deref_mut() {
            if index_pos == 0 {
                c.clear();
            }
            c.kv.resize(self.cfg.num_layers, None);
        }
        let cos = self.cos.narrow(0, index_pos, t)?;
        let sin = self.sin.narrow(0, index_pos, t)?;
        let mask = (t > 1).then(|| causal_mask(t, index_pos, x.device(), x.dtype()));
        let (nh, nkv, hd) = (
            self.cfg.num_heads,
            self.cfg.num_kv_heads,
            self.cfg.head_dim(),
        );
        let n_rep = nh / nkv;
        // (1, 1, t, T), once per query head of a group: rows r·t + i.
        let mask = mask
            .map(|m| {
                let m = m?;
                if n_rep == 1 {
                    Ok(m)
                } else {
                    Tensor::cat(&vec![&m; n_rep], 2)
                }
            })
            .transpose()?;
        let mut x = x.clone();
        for (layer, blk) in self.blocks.iter().enumerate() {
            let residual = x.clone();
            let h = rms_norm(&x, &blk.attn_norm, self.cfg.rms_norm_eps, ops)?;
            let heads =
                |y: Tensor, n: usize| y.reshape((b, t, n, hd))?.transpose(1, 2)?.contiguous();
            let (q, k, v) = match (&blk.qkv, lora::few_rows(&h)) {
                (Some(fused), true) => {
                    let y = fused.forward(&h.contiguous()?)?;
                    (
                        y.narrow(D::Minus1, 0, nh * hd)?,
                        y.narrow(D::Minus1, nh * hd, nkv * hd)?,
                        y.narrow(D::Minus1, (nh + nkv) * hd, nkv * hd)?,
                    )
                }
                _ => (blk.q.forward(&h)?, blk.k.forward(&h)?, blk.v.forward(&h)?),
            };
            let q = self.rope(&heads(q, nh)?, &cos, &sin, ops)?;
            let mut k = self.rope(&heads(k, nkv)?, &cos, &sin, ops)?;
            let mut v = heads(v, nkv)?;
            if let Some(c) = cache.as_deref_mut() {
                if let Some((pk, pv)) = &c.kv[layer] {
                    k = Tensor::cat(&[pk, &k], 2)?;
                    v = Tensor::cat(&[pv, &v], 2)?;
                }
                c.kv[layer] = Some((k.clone(), v.clone()));
            }
            // The query heads that share a key/value head are rows of one matmul against it
            // (b, nkv, n_rep·t, hd), instead of copying each key/value head n_rep times.
            let q = q.reshape((b, nkv, n_rep * t, hd))?;
            let mut scores = (q.matmul(&k.t()?)? / (hd as f64).sqrt())?;
            if let Some(m) = &mask {
                scores = scores.broadcast_add(m)?;
            }
            let probs = match ops {
                Ops::Fused => candle_nn::ops::softmax_last_dim(&scores)?,
                Ops::Differentiable => candle_nn::ops::softmax(&scores, D::Minus1)?,
            };
            let attn = probs
                .matmul(&v)?
                .reshape((b, nh, t, hd))?
                .transpose(1, 2)?
                .reshape((b, t, nh * hd))?;
            x = (residual + blk.o.forward(&attn)?)?;
            let residual = x.clone();
            let h = rms_norm(&x, &blk.ffn_norm, self.cfg.rms_norm_eps, ops)?;
            let (gate, up) = match (&blk.gate_up, lora::few_rows(&h)) {
                (Some(fused), true) => {
                    let y = fused.forward(&h.contiguous()?)?;
                    let n = self.cfg.intermediate_size;
                    (y.narrow(D::Minus1, 0, n)?, y.narrow(D::Minus1, n, n)?)
                }
                _ => (blk.gate.forward(&h)?, blk.up.forward(&h)?),
            };
            let swiglu = (candle_nn::ops::silu(&gate)? * up)?;
            x = (residual + blk.down.forward(&swiglu)?)?;
        }
        rms_norm(&x, &self.norm, self.cfg.rms_norm_eps, ops)
    }

    fn rope(&self, x: &Tensor, cos: &Tensor, sin: &Tensor, ops: Ops) -> Result<Tensor> {
        use candle_nn::rotary_emb as r;
        Ok(match (self.cfg.rope_interleaved, ops) {
            (true, Ops::Fused) => r::rope_i(x, cos, sin)?,
            (true, Ops::Differentiable) => r::rope_i_slow(x, cos, sin)?,
            (false, Ops::Fused) => r::rope(x, cos, sin)?,
            (false, Ops::Differentiable) => r::rope_slow(x, cos, sin)?,
        })
    }
}

/// (1, 1, t, offset + t): 0 where row i (position offset + i) may attend to column j (j ≤
/// offset + i), −∞ elsewhere.
fn causal_mask(
    t: usize,
    offset: usize,
    device: &Device,
    dtype: DType,
) -> candle_core::Result<Tensor> {
    let mask: Vec<f32> = (0..t)
        .flat_map(|i| {
            (0..t + offset).map(move |j| {
                if j <= i + offset {
                    0.0
                } else {
                    f32::NEG_INFINITY
                }
            })
        })
        .collect();
    Tensor::from_slice(&mask, (1, 1, t, t + offset), device)?.to_dtype(dtype)
}

fn rms_norm(x: &Tensor, weight: &Tensor, eps: f64, ops: Ops) -> Result<Tensor> {
    Ok(match ops {
        Ops::Fused => candle_nn::ops::rms_norm(&x.contiguous()?, weight, eps as f32)?,
        Ops::Differentiable => candle_nn::ops::rms_norm_slow(x, weight, eps as f32)?,
    })
}

/// cos / sin of position · θ^(−2i/d), (max_position, head_dim / 2).
fn rope_tables(cfg: &LlamaConfig, dtype: DType, device: &Device) -> Result<(Tensor, Tensor)> {
    let hd = cfg.head_dim();
    let inv: Vec<f32> = (0..hd / 2)
        .map(|i| 1.0 / cfg.rope_theta.powf(2.0 * i as f32 / hd as f32))
        .collect();
    let inv = Tensor::from_vec(inv, (1, hd / 2), device)?;
    let pos = Tensor::arange(0u32, cfg.max_position as u32, device)?
        .to_dtype(DType::F32)?
        .reshape((cfg.max_position, 1))?;
    let freqs = pos.matmul(&inv)?;
    Ok((freqs.cos()?.to_dtype(dtype)?, freqs.sin()?.to_dtype(dtype)?))
}
