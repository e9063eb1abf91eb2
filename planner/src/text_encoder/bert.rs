//! BERT's encoder as all-MiniLM-L6-v2 needs it: word, position and type embeddings with a layer
//! norm, then post-norm layers of multi-head self-attention and an erf-GELU feed-forward.
//!
//! The same candle operations in the same order as candle-transformers' `models::bert` (0.11,
//! Apache-2.0 / MIT, by the Candle authors; a test checks the token states bit for bit), here so
//! that the build does not compile that crate's hundred other models for this one: it was the
//! longest step of a first build's critical path (BENCHMARKS.md, "Evaluation at the controller's
//! pace"). Reference: Devlin et al., "BERT" (2018); Hugging Face `modeling_bert.py`.

use candle_core::{Module, Tensor, D};
use candle_nn::{embedding, layer_norm, linear, Embedding, LayerNorm, Linear, VarBuilder};
use serde::Deserialize;

/// The fields of a Hugging Face BERT `config.json` the encoder reads.
#[derive(Clone, Debug, Deserialize)]
pub struct Config {
    pub vocab_size: usize,
    pub hidden_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub intermediate_size: usize,
    pub hidden_act: String,
    pub max_position_embeddings: usize,
    pub type_vocab_size: usize,
    pub layer_norm_eps: f64,
}

struct Layer {
    query: Linear,
    key: Linear,
    value: Linear,
    attention_out: Linear,
    attention_norm: LayerNorm,
    intermediate: Linear,
    output: Linear,
    output_norm: LayerNorm,
}

pub struct Bert {
    word: Embedding,
    position: Embedding,
    token_type: Embedding,
    norm: LayerNorm,
    layers: Vec<Layer>,
    heads: usize,
}

impl Bert {
    /// The weights under `embeddings.` and `encoder.` (or `bert.…`, as some checkpoints name
    /// them).
    pub fn load(vb: VarBuilder, cfg: &Config) -> candle_core::Result<Bert> {
        if cfg.hidden_act != "gelu" {
            candle_core::bail!(
                "hidden_act {:?}: only \"gelu\" (erf) is supported",
                cfg.hidden_act
            );
        }
        if cfg.num_attention_heads == 0 || !cfg.hidden_size.is_multiple_of(cfg.num_attention_heads)
        {
            candle_core::bail!(
                "hidden_size {} does not split into {} heads",
                cfg.hidden_size,
                cfg.num_attention_heads
            );
        }
        let vb = if vb.contains_tensor("bert.embeddings.word_embeddings.weight") {
            vb.pp("bert")
        } else {
            vb
        };
        let (h, eps) = (cfg.hidden_size, cfg.layer_norm_eps);
        let e = vb.pp("embeddings");
        let layers = (0..cfg.num_hidden_layers)
            .map(|i| {
                let l = vb.pp(format!("encoder.layer.{i}"));
                let (a, s) = (l.pp("attention"), l.pp("attention").pp("self"));
                Ok(Layer {
                    query: linear(h, h, s.pp("query"))?,
                    key: linear(h, h, s.pp("key"))?,
                    value: linear(h, h, s.pp("value"))?,
                    attention_out: linear(h, h, a.pp("output").pp("dense"))?,
                    attention_norm: layer_norm(h, eps, a.pp("output").pp("LayerNorm"))?,
                    intermediate: linear(
                        h,
                        cfg.intermediate_size,
                        l.pp("intermediate").pp("dense"),
                    )?,
                    output: linear(cfg.intermediate_size, h, l.pp("output").pp("dense"))?,
                    output_norm: layer_norm(h, eps, l.pp("output").pp("LayerNorm"))?,
                })
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Bert {
            word: embedding(cfg.vocab_size, h, e.pp("word_embeddings"))?,
            position: embedding(cfg.max_position_embeddings, h, e.pp("position_embeddings"))?,
            token_type: embedding(cfg.type_vocab_size, h, e.pp("token_type_embeddings"))?,
            norm: layer_norm(h, eps, e.pp("LayerNorm"))?,
            layers,
            heads: cfg.num_attention_heads,
        })
    }

    /// Token ids (1, T), every token attended to and of type 0 → last-layer states (1, T, H).
    pub fn forward(&self, ids: &Tensor) -> candle_core::Result<Tensor> {
        let (_, t) = ids.dims2()?;
        let types = ids.zeros_like()?;
        let mut x = (self.word.forward(ids)? + self.token_type.forward(&types)?)?;
        let positions = Tensor::new((0..t as u32).collect::<Vec<_>>().as_slice(), ids.device())?;
        x = x.broadcast_add(&self.position.forward(&positions)?)?;
        x = self.norm.forward(&x)?;
        // Hugging Face's extended mask for an all-ones attention mask: (1 − 1) · f32::MIN.
        let ones = ids
            .ones_like()?
            .unsqueeze(1)?
            .unsqueeze(1)?
            .to_dtype(x.dtype())?;
        let mask = (ones.ones_like()? - &ones)?.broadcast_mul(
            &Tensor::try_from(f32::MIN)?
                .to_device(ids.device())?
                .to_dtype(x.dtype())?,
        )?;
        for layer in &self.layers {
            x = self.layer(layer, &x, &mask)?;
        }
        Ok(x)
    }

    fn layer(&self, l: &Layer, x: &Tensor, mask: &Tensor) -> candle_core::Result<Tensor> {
        let heads = |y: Tensor| -> candle_core::Result<Tensor> {
            let mut shape = y.dims().to_vec();
            let h = shape.pop().unwrap_or(0);
            shape.extend([self.heads, h / self.heads]);
            y.reshape(shape.as_slice())?.transpose(1, 2)?.contiguous()
        };
        let q = heads(l.query.forward(x)?)?;
        let k = heads(l.key.forward(x)?)?;
        let v = heads(l.value.forward(x)?)?;
        let width = x.dim(D::Minus1)? / self.heads;
        let scores = (q.matmul(&k.t()?)? / (width as f64).sqrt())?.broadcast_add(mask)?;
        let probs = candle_nn::ops::softmax(&scores, D::Minus1)?;
        let context = probs
            .matmul(&v)?
            .transpose(1, 2)?
            .contiguous()?
            .flatten_from(D::Minus2)?;
        let attended = l
            .attention_norm
            .forward(&(l.attention_out.forward(&context)? + x)?)?;
        let inner = l.intermediate.forward(&attended)?.gelu_erf()?;
        l.output_norm
            .forward(&(l.output.forward(&inner)? + attended)?)
    }
}
