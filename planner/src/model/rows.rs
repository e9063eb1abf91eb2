//! Inference without a graph: the decoder's weights copied once into plain rows (q, k and v
//! as one matrix, gate and up as another; f32, or quantised copies for short passes), a
//! key/value cache that grows in place, and a pass over
//! any number of new positions built from [`super::kernels`]. Candle's graph costs about twenty
//! small operations per layer and token, each allocating, and its cache concatenates every
//! earlier key and value at every token; for the 3.3M-parameter decoder that was most of a
//! step's time (BENCHMARKS.md, "Evaluation at the controller's pace"). A pass of one row (a
//! decoded token) multiplies with the kernels' matrix-vector product; a pass of many (a prompt)
//! with gemm through candle, which is faster there than anything written here.

use candle_core::quantized::k_quants::{BlockQ4_0, BlockQ8_0, GgmlType};

use super::q4::Q4Rows;
use super::q8::Q8Rows;
use candle_core::{DType, Device, Tensor};
use pulp::Simd;
use rayon::prelude::*;

use super::kernels::{add_scaled, dot, matmul_t, rms_norm, rope, silu_mul, softmax};
use super::llama::LlamaConfig;
use crate::error::{PlannerError, Result};

/// A weight matrix (out × in), as rows for short passes and as a tensor for gemm.
pub(super) struct Weight {
    /// f32 rows (with any adapter merged); empty once `quantized` serves the short passes.
    rows: Vec<f32>,
    graph: Tensor,
    /// Quantised rows for short passes: a decoded token reads every weight once, and these
    /// are a quarter (q8_0) or less of f32's bytes (BENCHMARKS.md "The row decoder for SmolLM2").
    quantized: Option<Blocks>,
    /// Where LoRA adapters sit on this matrix: the rows before them, which Q4_1 keeps as they
    /// came (a GGUF's own blocks), with the adapters applied beside ([`Side`]).
    base: Option<Vec<f32>>,
    sides: Vec<Side>,
}

/// A LoRA adapter beside quantised base rows, on output rows `offset..offset + n` (q, k or v
/// of the stacked matrix): `y += s · B (A x)`. Rank 8 on SmolLM2's q, k, v and o adds under 1%
/// to a layer's multiply-adds.
#[derive(Clone)]
pub(super) struct Side {
    pub offset: usize,
    /// A (rank × in), B (n × rank).
    pub a: Vec<f32>,
    pub b: Vec<f32>,
    pub rank: usize,
    pub scale: f32,
}

impl Side {
    /// `out (m × width) += s · B (A x)` for rows `x` of width `k`.
    #[inline(always)]
    fn add<S: Simd>(&self, simd: S, x: &[f32], k: usize, out: &mut [f32]) {
        let m = x.len() / k;
        let width = out.len() / m.max(1);
        let n = self.b.len() / self.rank.max(1);
        let mut ax = vec![0.0; m * self.rank];
        matmul_t(simd, x, &self.a, k, &mut ax);
        let mut bax = vec![0.0; m * n];
        matmul_t(simd, &ax, &self.b, self.rank, &mut bax);
        for (o, d) in out.chunks_exact_mut(width).zip(bax.chunks_exact(n)) {
            for (v, add) in o[self.offset..self.offset + n].iter_mut().zip(d) {
                *v += self.scale * add;
            }
        }
    }
}

/// The block formats short passes can read.
enum Blocks {
    /// 8-bit integers and an f32 scale a block of 32 ([`super::q8`]): several input rows per
    /// pass over the weights.
    Q8_0(Q8Rows),
    /// 18 bytes a block of 32, one input row at a time (candle's dot product against a q8_0
    /// copy of the row).
    Q4_0(Vec<BlockQ4_0>),
    /// 4-bit steps with an f32 step and minimum a block of 32 ([`super::q4`]), several input
    /// rows per pass.
    Q4_1(Q4Rows),
}

/// The formats [`RowDecoder::quantize`] offers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RowFormat {
    Q8_0,
    Q4_0,
    /// The projections in Q4_1 (a Q4_1 GGUF's own blocks, any adapter beside them) and the
    /// head in q8_0 (SmolLM2's file keeps its embeddings, the tied head, in Q8_0).
    Q4_1,
}

/// Rows a pass may have and still run on q8_0 copies: a token, or a speculative guess.
/// Longer prompts multiply with candle's f32 gemm.
pub const Q8_PASS_ROWS: usize = 16;

impl Blocks {
    fn new(format: RowFormat, rows: &[f32], k: usize) -> Blocks {
        match format {
            RowFormat::Q8_0 => Blocks::Q8_0(Q8Rows::new(rows, k)),
            RowFormat::Q4_0 => Blocks::Q4_0(quantize_as(rows)),
            RowFormat::Q4_1 => Blocks::Q4_1(Q4Rows::new(rows, k)),
        }
    }

    /// Whether a pass of `m` rows runs on these copies.
    fn serves(&self, m: usize) -> bool {
        match self {
            Blocks::Q8_0(_) | Blocks::Q4_1(_) => m <= Q8_PASS_ROWS,
            Blocks::Q4_0(_) => m == 1,
        }
    }

    /// `out = x · Wᵀ` for rows `x` ([`Blocks::serves`] their number).
    fn matmul(&self, x: &[f32], out: &mut [f32]) {
        match self {
            Blocks::Q8_0(w) => w.matmul(x, out),
            Blocks::Q4_0(w) => q_matvec(w, x, out),
            Blocks::Q4_1(w) => w.matmul(x, out),
        }
    }
}

/// Output rows a task of a quantised one-row pass takes at least (fewer tasks cost more to
/// hand out than they save).
const Q_ROWS_PER_TASK: usize = 64;

/// Multiply-adds of a pass's attention scores from which its heads go to rayon's threads.
const PARALLEL_ATTENTION_MACS: usize = 1 << 17;

/// `x` (a multiple of 32 long) as blocks of `T`.
fn quantize_as<T: GgmlType>(x: &[f32]) -> Vec<T> {
    let mut xq = vec![T::zeros(); x.len() / T::BLCK_SIZE];
    T::from_float(x, &mut xq);
    xq
}

/// `x` as q8_0 blocks, the form the dot products of q8_0 and q4_0 rows read.
fn quantize_row(x: &[f32]) -> Vec<BlockQ8_0> {
    quantize_as(x)
}

/// `out = x · Wᵀ` for one row `x` against quantised rows `w`, split over rayon's threads.
fn q_matvec<T: GgmlType<VecDotType = BlockQ8_0>>(w: &[T], x: &[f32], out: &mut [f32]) {
    let k = x.len();
    let per = k / T::BLCK_SIZE;
    let xq = quantize_row(x);
    let threads = rayon::current_num_threads().max(1);
    let chunk = out.len().div_ceil(threads).max(Q_ROWS_PER_TASK);
    out.par_chunks_mut(chunk).enumerate().for_each(|(c, o)| {
        for (j, v) in o.iter_mut().enumerate() {
            let r = c * chunk + j;
            *v = T::vec_dot(k, &w[r * per..(r + 1) * per], &xq);
        }
    });
}

impl Weight {
    pub(super) fn new(w: &Tensor) -> Result<Weight> {
        let graph = w
            .to_dtype(DType::F32)?
            .to_device(&Device::Cpu)?
            .contiguous()?;
        Ok(Weight {
            rows: graph.flatten_all()?.to_vec1::<f32>()?,
            graph,
            quantized: None,
            base: None,
            sides: Vec::new(),
        })
    }

    /// `merged` (out × in): `base` with the LoRA adapters `sides` on some of its rows, merged
    /// (as [`super::lora::Proj::merge`] merges them). Prompts and f32 rows use `merged`;
    /// [`RowFormat::Q4_1`] quantises `base` and keeps the adapters beside.
    pub(super) fn adapted(merged: &Tensor, base: &Tensor, sides: Vec<Side>) -> Result<Weight> {
        let mut weight = Weight::new(merged)?;
        if sides.is_empty() {
            return Ok(weight);
        }
        let (n, k) = weight.graph.dims2()?;
        for side in &sides {
            let rows = side.b.len() / side.rank.max(1);
            if side.a.len() != side.rank * k || side.offset + rows > n {
                return Err(PlannerError::Invalid(format!(
                    "an adapter of rank {} on rows {}..{} does not fit a {n} × {k} weight",
                    side.rank,
                    side.offset,
                    side.offset + rows
                )));
            }
        }
        weight.base = Some(base.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?);
        weight.sides = sides;
        Ok(weight)
    }

    /// Serve short passes from quantised copies of the rows (prompts keep f32 gemm).
    fn quantize(&mut self, format: RowFormat, k: usize) -> Result<()> {
        if !k.is_multiple_of(32) {
            return Err(PlannerError::Invalid(format!(
                "{format:?} packs 32 weights a block; rows of {k} are not whole blocks"
            )));
        }
        self.quantized = Some(match (&self.base, format) {
            (Some(base), RowFormat::Q4_1) => Blocks::new(format, base, k),
            _ => {
                self.sides.clear();
                Blocks::new(format, &self.rows, k)
            }
        });
        (self.rows, self.base) = (Vec::new(), None);
        Ok(())
    }

    #[cfg(test)]
    pub(super) fn apply_for_test(&self, x: &[f32], k: usize, out: &mut [f32]) {
        self.apply(pulp::Scalar::new(), x, k, out).unwrap();
    }

    #[cfg(test)]
    pub(super) fn quantize_for_test(&mut self, format: RowFormat, k: usize) {
        self.quantize(format, k).unwrap();
    }

    /// `out = x · Wᵀ` for rows `x` of width `k`.
    #[inline(always)]
    fn apply<S: Simd>(&self, simd: S, x: &[f32], k: usize, out: &mut [f32]) -> Result<()> {
        let m = x.len() / k;
        match &self.quantized {
            Some(q) if q.serves(m) => {
                q.matmul(x, out);
                for side in &self.sides {
                    side.add(simd, x, k, out);
                }
                return Ok(());
            }
            None if m <= 1 => {
                matmul_t(simd, x, &self.rows, k, out);
                return Ok(());
            }
            _ => {}
        }
        let y = Tensor::from_slice(x, (m, k), &Device::Cpu)?.matmul(&self.graph.t()?)?;
        out.copy_from_slice(&y.flatten_all()?.to_vec1::<f32>()?);
        Ok(())
    }
}

/// One block's weights.
pub(super) struct LayerRows {
    pub attn_norm: Vec<f32>,
    /// q, k and v stacked: ((heads + 2 · kv heads) · head width) × hidden.
    pub qkv: Weight,
    pub o: Weight,
    pub ffn_norm: Vec<f32>,
    /// gate and up stacked: (2 · FFN width) × hidden.
    pub gate_up: Weight,
    pub down: Weight,
}

/// A Llama decoder's weights as rows, for inference on the CPU.
pub struct RowDecoder {
    cfg: LlamaConfig,
    embed: Vec<f32>,
    layers: Vec<LayerRows>,
    norm: Vec<f32>,
    /// The output head (vocabulary × hidden); `None`: the embeddings (tied).
    head: Option<Vec<f32>>,
    /// The head quantised, for the logits of a short pass ([`RowDecoder::quantize`]).
    head_q: Option<Blocks>,
    /// cos and sin of position · θ^(−2i/d): max_position × head_dim / 2.
    cos: Vec<f32>,
    sin: Vec<f32>,
}

/// Keys and values of the positions fed so far, per layer, position-major
/// (position × kv heads × head width), so appending is a copy to the end.
#[derive(Clone, Debug, Default)]
pub struct RowCache {
    len: usize,
    kv: Vec<(Vec<f32>, Vec<f32>)>,
}

impl RowCache {
    /// Positions held.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Forget every position from `len` on.
    pub fn truncate(&mut self, len: usize) {
        if len >= self.len {
            return;
        }
        for (k, v) in &mut self.kv {
            let width = k.len() / self.len.max(1);
            k.truncate(len * width);
            v.truncate(len * width);
        }
        self.len = len;
    }
}

/// Scratch rows of one pass.
struct Pass {
    normed: Vec<f32>,
    qkv: Vec<f32>,
    attn: Vec<f32>,
    out: Vec<f32>,
    gate_up: Vec<f32>,
    act: Vec<f32>,
}

impl RowDecoder {
    pub(super) fn from_parts(
        cfg: LlamaConfig,
        embed: Vec<f32>,
        layers: Vec<LayerRows>,
        norm: Vec<f32>,
        head: Option<Vec<f32>>,
        (cos, sin): (Vec<f32>, Vec<f32>),
    ) -> RowDecoder {
        RowDecoder {
            cfg,
            embed,
            layers,
            norm,
            head,
            head_q: None,
            cos,
            sin,
        }
    }

    /// Decode from `format` copies of every projection and of the head, as llama.cpp decodes a
    /// quantised file: a token, or up to [`Q8_PASS_ROWS`] of them in q8_0 (a speculative
    /// guess); longer prompts keep the f32 gemm.
    pub fn quantize(&mut self, format: RowFormat) -> Result<()> {
        let c = &self.cfg;
        let (h, qw, ffn) = (
            c.hidden_size,
            c.num_heads * c.head_dim(),
            c.intermediate_size,
        );
        for layer in &mut self.layers {
            layer.qkv.quantize(format, h)?;
            layer.o.quantize(format, qw)?;
            layer.gate_up.quantize(format, h)?;
            layer.down.quantize(format, ffn)?;
        }
        let head = self.head.as_deref().unwrap_or(&self.embed);
        let head_format = match format {
            RowFormat::Q4_1 => RowFormat::Q8_0,
            other => other,
        };
        self.head_q = Some(Blocks::new(head_format, head, h));
        Ok(())
    }

    /// The embeddings of `ids`, one row each.
    pub fn embed(&self, ids: &[u32]) -> Result<Vec<f32>> {
        let h = self.cfg.hidden_size;
        let mut rows = Vec::with_capacity(ids.len() * h);
        for &id in ids {
            let at = id as usize * h;
            let row = self.embed.get(at..at + h).ok_or_else(|| {
                PlannerError::Invalid(format!(
                    "token id {id} is outside the vocabulary of {}",
                    self.cfg.vocab_size
                ))
            })?;
            rows.extend_from_slice(row);
        }
        Ok(rows)
    }

    /// Rows `x` (t × hidden) at the positions after `cache`'s → their final hidden states
    /// (after the last norm), t × hidden; their keys and values are appended to `cache`.
    pub fn forward(&self, x: &[f32], cache: &mut RowCache) -> Result<Vec<f32>> {
        let h = self.cfg.hidden_size;
        if x.is_empty() || !x.len().is_multiple_of(h) {
            return Err(PlannerError::Invalid(format!(
                "{} input values are not whole rows of {h}",
                x.len()
            )));
        }
        let t = x.len() / h;
        if cache.len + t > self.cfg.max_position {
            return Err(PlannerError::Table {
                path: "<prompt>".into(),
                message: format!(
                    "{} positions exceed the model's context of {}",
                    cache.len + t,
                    self.cfg.max_position
                ),
            });
        }
        pulp::Arch::new().dispatch(Forward {
            decoder: self,
            x,
            t,
            cache,
        })
    }

    #[inline(always)]
    fn forward_body<S: Simd>(
        &self,
        simd: S,
        x: &[f32],
        t: usize,
        cache: &mut RowCache,
    ) -> Result<Vec<f32>> {
        let c = &self.cfg;
        let (h, hd, nh, nkv) = (c.hidden_size, c.head_dim(), c.num_heads, c.num_kv_heads);
        let (ffn, eps) = (c.intermediate_size, c.rms_norm_eps as f32);
        let (qw, kvw) = (nh * hd, nkv * hd);
        let width = qw + 2 * kvw;
        let n_rep = nh / nkv;
        let scale = 1.0 / (hd as f32).sqrt();
        let start = cache.len;
        cache.kv.resize_with(self.layers.len(), Default::default);
        let mut x = x.to_vec();
        let mut p = Pass {
            normed: vec![0.0; t * h],
            qkv: vec![0.0; t * width],
            attn: vec![0.0; t * qw],
            out: vec![0.0; t * h],
            gate_up: vec![0.0; t * 2 * ffn],
            act: vec![0.0; t * ffn],
        };
        let half = hd / 2;
        for (layer, (keys, values)) in self.layers.iter().zip(cache.kv.iter_mut()) {
            rms_norm(simd, &x, &layer.attn_norm, eps, &mut p.normed);
            layer.qkv.apply(simd, &p.normed, h, &mut p.qkv)?;
            for (r, row) in p.qkv.chunks_exact_mut(width).enumerate() {
                let at = (start + r) * half;
                let (cos, sin) = (&self.cos[at..at + half], &self.sin[at..at + half]);
                for head in row[..qw + kvw].chunks_exact_mut(hd) {
                    rope(head, cos, sin, c.rope_interleaved);
                }
                keys.extend_from_slice(&row[qw..qw + kvw]);
                values.extend_from_slice(&row[qw + kvw..]);
            }
            p.attn.fill(0.0);
            // Each (row, head) a task: a decoded token of a pretrained backbone attends to
            // hundreds of positions in every layer.
            let (qkv, keys, values) = (&p.qkv, &*keys, &*values);
            let head_row = |scores: &mut Vec<f32>, (i, out): (usize, &mut [f32])| {
                let (r, head) = (i / nh, i % nh);
                let seen = start + r + 1;
                scores.resize(seen, 0.0);
                let task = HeadAttention {
                    q: &qkv[r * width + head * hd..r * width + (head + 1) * hd],
                    keys,
                    values,
                    offset: (head / n_rep) * hd,
                    stride: kvw,
                    scale,
                    scores: &mut scores[..seen],
                    out,
                };
                // A closure run by rayon is compiled without the caller's target features:
                // dispatch again, so the kernels inline into a function that has them.
                pulp::Arch::new().dispatch(task);
            };
            // Small passes (the tiny decoder's) stay on this thread: handing them out costs more.
            if t * nh * (start + t) * hd >= PARALLEL_ATTENTION_MACS {
                p.attn
                    .par_chunks_mut(hd)
                    .enumerate()
                    .for_each_init(Vec::new, head_row);
            } else {
                let mut scores = Vec::new();
                for chunk in p.attn.chunks_mut(hd).enumerate() {
                    head_row(&mut scores, chunk);
                }
            }
            layer.o.apply(simd, &p.attn, qw, &mut p.out)?;
            for (a, b) in x.iter_mut().zip(&p.out) {
                *a += b;
            }
            rms_norm(simd, &x, &layer.ffn_norm, eps, &mut p.normed);
            layer.gate_up.apply(simd, &p.normed, h, &mut p.gate_up)?;
            for (gu, act) in p
                .gate_up
                .chunks_exact_mut(2 * ffn)
                .zip(p.act.chunks_exact_mut(ffn))
            {
                let (gate, up) = gu.split_at_mut(ffn);
                silu_mul(gate, up);
                act.copy_from_slice(gate);
            }
            layer.down.apply(simd, &p.act, ffn, &mut p.out)?;
            for (a, b) in x.iter_mut().zip(&p.out) {
                *a += b;
            }
        }
        cache.len = start + t;
        rms_norm(simd, &x, &self.norm, eps, &mut p.normed);
        Ok(p.normed)
    }

    /// The logits (vocabulary) of the last row of a [`RowDecoder::forward`]'s output.
    pub fn last_logits(&self, hidden: &[f32]) -> Vec<f32> {
        let h = self.cfg.hidden_size;
        let last = hidden.len().saturating_sub(h) / h * h;
        self.logits(&hidden[last..])
    }

    /// The logits of every row of a [`RowDecoder::forward`]'s output, rows × vocabulary.
    pub fn logits(&self, hidden: &[f32]) -> Vec<f32> {
        pulp::Arch::new().dispatch(Head {
            decoder: self,
            hidden,
        })
    }

    #[inline(always)]
    fn logits_body<S: Simd>(&self, simd: S, hidden: &[f32]) -> Vec<f32> {
        let head = self.head.as_deref().unwrap_or(&self.embed);
        let h = self.cfg.hidden_size;
        let rows = &hidden[..hidden.len() / h * h];
        if let Some(q) = self.head_q.as_ref().filter(|q| q.serves(rows.len() / h)) {
            let mut out = vec![0.0; rows.len() / h * self.cfg.vocab_size];
            q.matmul(rows, &mut out);
            return out;
        }
        let mut out = vec![0.0; rows.len() / h * (head.len() / h)];
        matmul_t(simd, rows, head, h, &mut out);
        out
    }
}

/// [`RowDecoder::forward`]'s pass, compiled for each instruction set pulp dispatches to (the
/// kernels are `#[inline(always)]`, so they are compiled into it).
struct Forward<'a> {
    decoder: &'a RowDecoder,
    x: &'a [f32],
    t: usize,
    cache: &'a mut RowCache,
}

impl pulp::WithSimd for Forward<'_> {
    type Output = Result<Vec<f32>>;

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> Result<Vec<f32>> {
        self.decoder.forward_body(simd, self.x, self.t, self.cache)
    }
}

/// One row's attention for one query head over the positions in the cache.
struct HeadAttention<'a> {
    q: &'a [f32],
    keys: &'a [f32],
    values: &'a [f32],
    /// Where the head's key/value group starts in a position's row, and the row's width.
    offset: usize,
    stride: usize,
    scale: f32,
    scores: &'a mut [f32],
    out: &'a mut [f32],
}

impl pulp::WithSimd for HeadAttention<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) {
        let hd = self.q.len();
        for (pos, s) in self.scores.iter_mut().enumerate() {
            let at = pos * self.stride + self.offset;
            *s = dot(simd, self.q, &self.keys[at..at + hd]) * self.scale;
        }
        softmax(self.scores);
        for (pos, &s) in self.scores.iter().enumerate() {
            let at = pos * self.stride + self.offset;
            add_scaled(simd, self.out, s, &self.values[at..at + hd]);
        }
    }
}

/// [`RowDecoder::logits`]'s matmul, dispatched as [`Forward`].
struct Head<'a> {
    decoder: &'a RowDecoder,
    hidden: &'a [f32],
}

impl pulp::WithSimd for Head<'_> {
    type Output = Vec<f32>;

    #[inline(always)]
    fn with_simd<S: Simd>(self, simd: S) -> Vec<f32> {
        self.decoder.logits_body(simd, self.hidden)
    }
}
