//! q8_0 matrix products for the row decoder: weights as 8-bit integers with one scale per block
//! of 32 (ggml's q8_0, the same rounding and the same f16 scales, kept as f32), multiplied by
//! input rows quantised the same way, several input rows per pass over the weights.
//!
//! Candle's q8_0 product takes one weight row and one input row per call, so a pass of a few
//! tokens cost nearly as many passes of one (BENCHMARKS.md "A q8_0 kernel and a drafted I
//! saw"). Here each weight block is loaded once and multiplied into every input row of a group,
//! and the weight rows are split over rayon's threads.

use rayon::prelude::*;

/// Weights a block.
pub const BLOCK: usize = 32;

/// Weight rows a task takes at least (fewer cost more to hand out than they save).
const ROWS_PER_TASK: usize = 32;

/// A matrix (n × k) as q8_0 blocks: `quants[r·k..]` is row r, `scales[r·k/32..]` its scales.
#[derive(Clone, Debug)]
pub struct Q8Rows {
    k: usize,
    quants: Vec<i8>,
    scales: Vec<f32>,
}

/// `x` (a multiple of [`BLOCK`] long) quantised as ggml's q8_0 does: each block's scale is its
/// largest magnitude over 127, rounded to f16; each value `round(x / scale)`, computed with the
/// scale before that rounding.
pub fn quantize(x: &[f32], quants: &mut [i8], scales: &mut [f32]) {
    for ((block, q), s) in x
        .chunks_exact(BLOCK)
        .zip(quants.chunks_exact_mut(BLOCK))
        .zip(scales.iter_mut())
    {
        let amax = block.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let d = amax / 127.0;
        let id = if d != 0.0 { 1.0 / d } else { 0.0 };
        *s = half::f16::from_f32(d).to_f32();
        for (q, v) in q.iter_mut().zip(block) {
            *q = (v * id).round() as i8;
        }
    }
}

impl Q8Rows {
    /// Rows of width `k` (a multiple of [`BLOCK`]; the caller checks) quantised.
    pub fn new(w: &[f32], k: usize) -> Q8Rows {
        let mut quants = vec![0; w.len()];
        let mut scales = vec![0.0; w.len() / BLOCK];
        quantize(w, &mut quants, &mut scales);
        Q8Rows { k, quants, scales }
    }

    /// Output rows (the matrix's n).
    pub fn rows(&self) -> usize {
        self.quants.len() / self.k.max(1)
    }

    /// `out (m × n) = x (m × k) · Wᵀ`, each row of `x` quantised to q8_0 first.
    pub fn matmul(&self, x: &[f32], out: &mut [f32]) {
        let k = self.k;
        let m = x.len() / k;
        let mut xq = vec![0i8; m * k];
        let mut xs = vec![0.0f32; m * k / BLOCK];
        quantize(x, &mut xq, &mut xs);
        by_weight_row(self.rows(), m, out, |r, row_out| {
            let wq = &self.quants[r * k..(r + 1) * k];
            let ws = &self.scales[r * k / BLOCK..(r + 1) * k / BLOCK];
            dot_rows(wq, ws, &xq, &xs, row_out);
        });
    }
}

/// `out (m × n)` filled by `row(r, outs)`, which writes weight row r's product with each of
/// the m input rows into `outs`; the weight rows are split over rayon's threads, and each task
/// writes one contiguous range (n × m), moved into place after.
pub(super) fn by_weight_row(
    n: usize,
    m: usize,
    out: &mut [f32],
    row: impl Fn(usize, &mut [f32]) + Sync,
) {
    let threads = rayon::current_num_threads().max(1);
    let chunk = n.div_ceil(threads).max(ROWS_PER_TASK);
    let mut by_row = if m == 1 {
        Vec::new()
    } else {
        vec![0.0f32; n * m]
    };
    let target: &mut [f32] = if m == 1 { out } else { &mut by_row };
    target
        .par_chunks_mut(chunk * m)
        .enumerate()
        .for_each(|(c, o)| {
            for (j, row_out) in o.chunks_exact_mut(m).enumerate() {
                row(c * chunk + j, row_out);
            }
        });
    if m > 1 {
        for (r, outs) in by_row.chunks_exact(m).enumerate() {
            for (i, v) in outs.iter().enumerate() {
                out[i * n + r] = *v;
            }
        }
    }
}

/// `out[i] = w · x_i` for one quantised weight row against every quantised input row.
fn dot_rows(wq: &[i8], ws: &[f32], xq: &[i8], xs: &[f32], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if let Some(simd) = pulp::x86::V3::try_new() {
        return pulp::Simd::vectorize(
            simd,
            avx2::DotRows {
                simd,
                wq,
                ws,
                xq,
                xs,
                out,
            },
        );
    }
    dot_rows_scalar(wq, ws, xq, xs, out);
}

/// [`dot_rows`] without SIMD: per block the integer sum, times both scales.
fn dot_rows_scalar(wq: &[i8], ws: &[f32], xq: &[i8], xs: &[f32], out: &mut [f32]) {
    let k = wq.len();
    let nb = k / BLOCK;
    for (i, o) in out.iter_mut().enumerate() {
        let (q, s) = (&xq[i * k..(i + 1) * k], &xs[i * nb..(i + 1) * nb]);
        let mut total = 0.0f32;
        for (b, (wb, xb)) in wq
            .chunks_exact(BLOCK)
            .zip(q.chunks_exact(BLOCK))
            .enumerate()
        {
            let sum: i32 = wb
                .iter()
                .zip(xb)
                .map(|(a, c)| i32::from(*a) * i32::from(*c))
                .sum();
            total += sum as f32 * (ws[b] * s[b]);
        }
        *o = total;
    }
}

/// The AVX2 kernel, through pulp's safe wrappers of the intrinsics (the workspace forbids
/// unsafe code): compiled with AVX2 and FMA inside `V3::vectorize`.
#[cfg(target_arch = "x86_64")]
pub(super) mod avx2 {
    use pulp::bytemuck;
    use pulp::x86::V3;
    use std::arch::x86_64::{__m256, __m256i};

    use super::BLOCK;

    /// Input rows a group multiplies at once: one accumulator each, with the weight block and
    /// its magnitudes held in registers between them.
    pub(in crate::model) const GROUP: usize = 4;

    /// [`super::dot_rows`] on AVX2: the signs of each weight byte moved onto the input's
    /// (`sign`), so that `maddubs` multiplies unsigned magnitudes by signed inputs; q8_0 stays
    /// within ±127, so no product pair saturates 16 bits.
    pub(super) struct DotRows<'a> {
        pub simd: V3,
        pub wq: &'a [i8],
        pub ws: &'a [f32],
        pub xq: &'a [i8],
        pub xs: &'a [f32],
        pub out: &'a mut [f32],
    }

    impl pulp::WithSimd for DotRows<'_> {
        type Output = ();

        #[inline(always)]
        fn with_simd<S: pulp::Simd>(mut self, _: S) {
            // The kernel reads the rest of `self` while the groups write `out`.
            let out = std::mem::take(&mut self.out);
            in_groups(
                out,
                |i, acc| group::<GROUP>(&self, i, acc),
                |i, acc| group::<1>(&self, i, acc),
            );
        }
    }

    /// `out` filled a group of [`GROUP`] input rows at a time (`four(first, outputs)`), then
    /// the rows left one by one (`one`).
    #[inline(always)]
    pub(in crate::model) fn in_groups(
        out: &mut [f32],
        mut four: impl FnMut(usize, &mut [f32; GROUP]),
        mut one: impl FnMut(usize, &mut [f32; 1]),
    ) {
        let m = out.len();
        let mut i = 0;
        while i + GROUP <= m {
            let mut acc = [0.0; GROUP];
            four(i, &mut acc);
            out[i..i + GROUP].copy_from_slice(&acc);
            i += GROUP;
        }
        while i < m {
            let mut acc = [0.0; 1];
            one(i, &mut acc);
            out[i] = acc[0];
            i += 1;
        }
    }

    #[inline(always)]
    fn load(bytes: &[i8]) -> __m256i {
        bytemuck::pod_read_unaligned(bytemuck::cast_slice(&bytes[..BLOCK]))
    }

    /// Input rows `first..first + G` against the weight row.
    #[inline(always)]
    fn group<const G: usize>(d: &DotRows<'_>, first: usize, out: &mut [f32; G]) {
        let simd = d.simd;
        let k = d.wq.len();
        let nb = k / BLOCK;
        let ones = simd.avx._mm256_set1_epi16(1);
        let mut acc: [__m256; G] = [simd.avx._mm256_setzero_ps(); G];
        let rows: [&[i8]; G] = std::array::from_fn(|g| &d.xq[(first + g) * k..(first + g + 1) * k]);
        let scales: [&[f32]; G] =
            std::array::from_fn(|g| &d.xs[(first + g) * nb..(first + g + 1) * nb]);
        for (b, (wb, &wscale)) in d.wq.chunks_exact(BLOCK).zip(d.ws).enumerate() {
            let w = load(wb);
            let magnitude = simd.avx2._mm256_sign_epi8(w, w);
            for g in 0..G {
                let x = load(&rows[g][b * BLOCK..]);
                let signed = simd.avx2._mm256_sign_epi8(x, w);
                let pairs = simd.avx2._mm256_maddubs_epi16(magnitude, signed);
                let sums = simd
                    .avx
                    ._mm256_cvtepi32_ps(simd.avx2._mm256_madd_epi16(pairs, ones));
                let scale = simd.avx._mm256_set1_ps(wscale * scales[g][b]);
                acc[g] = simd.fma._mm256_fmadd_ps(sums, scale, acc[g]);
            }
        }
        for (o, a) in out.iter_mut().zip(acc) {
            *o = sum(simd, a);
        }
    }

    /// The eight lanes added.
    #[inline(always)]
    pub(in crate::model) fn sum(simd: V3, v: __m256) -> f32 {
        let quad = simd.sse._mm_add_ps(
            simd.avx._mm256_castps256_ps128(v),
            simd.avx._mm256_extractf128_ps::<1>(v),
        );
        let pair = simd
            .sse
            ._mm_add_ps(quad, simd.sse._mm_movehl_ps(quad, quad));
        let one = simd
            .sse
            ._mm_add_ss(pair, simd.sse._mm_shuffle_ps::<1>(pair, pair));
        simd.sse._mm_cvtss_f32(one)
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use candle_core::quantized::k_quants::{BlockQ8_0, GgmlType};

    /// `n` values from a fixed sequence, uniform over ±1.5.
    pub(in crate::model) fn values(n: usize, mut seed: u64) -> Vec<f32> {
        (0..n)
            .map(|_| {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((seed >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 3.0
            })
            .collect()
    }

    /// Every product equals candle's q8_0 dot product of the same rows (its own quantisation
    /// of both), for passes of 1 to 9 input rows (groups of four and what is left), on the
    /// AVX2 path and the scalar one; and stays near the f32 product.
    #[test]
    fn products_match_candles_q8_0_dot_products() {
        let (n, k) = (70, 96);
        let w = values(n * k, 1);
        let q = Q8Rows::new(&w, k);
        let mut wb = vec![BlockQ8_0::zeros(); n * k / BLOCK];
        BlockQ8_0::from_float(&w, &mut wb);
        for m in [1usize, 2, 4, 5, 9] {
            let x = values(m * k, 10 + m as u64);
            let mut out = vec![0.0; m * n];
            q.matmul(&x, &mut out);
            let mut xb = vec![BlockQ8_0::zeros(); m * k / BLOCK];
            BlockQ8_0::from_float(&x, &mut xb);
            let (mut xq, mut xs) = (vec![0; m * k], vec![0.0; m * k / BLOCK]);
            quantize(&x, &mut xq, &mut xs);
            for i in 0..m {
                for r in 0..n {
                    let nb = k / BLOCK;
                    let want =
                        BlockQ8_0::vec_dot(k, &wb[r * nb..(r + 1) * nb], &xb[i * nb..(i + 1) * nb]);
                    let got = out[i * n + r];
                    assert!(
                        (got - want).abs() <= 1e-4 * want.abs().max(1.0),
                        "{m} {i} {r}: {got} {want}"
                    );
                    let mut scalar = [0.0];
                    dot_rows_scalar(
                        &q.quants[r * k..(r + 1) * k],
                        &q.scales[r * nb..(r + 1) * nb],
                        &xq[i * k..(i + 1) * k],
                        &xs[i * nb..(i + 1) * nb],
                        &mut scalar,
                    );
                    assert!(
                        (scalar[0] - want).abs() <= 1e-4 * want.abs().max(1.0),
                        "scalar {m} {i} {r}"
                    );
                    // Rounding moves each value by at most half its block's step (largest
                    // magnitude over 127): the f32 product is within the sum of those moves.
                    let (wr, xr) = (&w[r * k..(r + 1) * k], &x[i * k..(i + 1) * k]);
                    let exact: f32 = wr.iter().zip(xr).map(|(a, b)| a * b).sum();
                    let step = |v: &[f32]| v.iter().fold(0.0f32, |m, a| m.max(a.abs())) / 127.0;
                    let bound: f32 = wr
                        .chunks(BLOCK)
                        .zip(xr.chunks(BLOCK))
                        .map(|(a, b)| {
                            let (ea, eb) = (step(a) / 2.0 * 1.01, step(b) / 2.0 * 1.01);
                            a.iter()
                                .zip(b)
                                .map(|(p, q)| p.abs() * eb + q.abs() * ea + ea * eb)
                                .sum::<f32>()
                        })
                        .sum();
                    assert!(
                        (got - exact).abs() <= bound + 1e-4,
                        "{got} against f32 {exact}, bound {bound}"
                    );
                }
            }
        }
    }
}
