//! Q4_1 matrix products for the row decoder: ggml's Q4_1 blocks (32 weights as 4-bit steps
//! `q` above a minimum, `w = d·q + m`, with `d` and `m` in f16, kept as f32), multiplied by
//! input rows quantised to q8_0, several input rows per pass over the weights.
//!
//! SmolLM2-135M ships its projections in Q4_1. Dequantised and quantised again here, a
//! block comes back exactly as the file has it (its smallest step is 0 and its largest 15, so
//! the minimum and the step are found again), so decoding reads the file's own 4-bit weights:
//! 0.75 bytes a weight against q8_0's 1.125 (BENCHMARKS.md "SmolLM2 on the 140, and Q4_1 rows"). A block's product
//! with a q8_0 input block `x = s·p` is `d·s·Σ q·p + m·s·Σ p`; the input's sums `s·Σ p` are
//! computed once per row.

use super::q8::{self, BLOCK};

/// A matrix (n × k) as Q4_1 blocks: row r's nibbles are `nibbles[r·k/2..]` (byte j of a block
/// holds weight j in its low half and weight j + 16 in its high half, as ggml packs them), its
/// steps and minima `steps[r·k/32..]` and `mins[r·k/32..]`.
#[derive(Clone, Debug)]
pub struct Q4Rows {
    k: usize,
    nibbles: Vec<u8>,
    steps: Vec<f32>,
    mins: Vec<f32>,
}

impl Q4Rows {
    /// Rows of width `k` (a multiple of [`BLOCK`]; the caller checks) quantised as ggml's
    /// `quantize_row_q4_1` does: the step is the block's range over 15, both rounded to f16,
    /// each value `(x − min) / step + 0.5` truncated, computed before that rounding.
    pub fn new(w: &[f32], k: usize) -> Q4Rows {
        let blocks = w.len() / BLOCK;
        let mut nibbles = vec![0u8; w.len() / 2];
        let (mut steps, mut mins) = (vec![0.0; blocks], vec![0.0; blocks]);
        for (b, block) in w.chunks_exact(BLOCK).enumerate() {
            let (min, max) = block
                .iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), v| {
                    (lo.min(*v), hi.max(*v))
                });
            let d = (max - min) / 15.0;
            let id = if d != 0.0 { 1.0 / d } else { 0.0 };
            steps[b] = half::f16::from_f32(d).to_f32();
            mins[b] = half::f16::from_f32(min).to_f32();
            let step = |v: f32| (((v - min) * id + 0.5) as u8).min(15);
            for j in 0..BLOCK / 2 {
                nibbles[b * BLOCK / 2 + j] = step(block[j]) | (step(block[j + BLOCK / 2]) << 4);
            }
        }
        Q4Rows {
            k,
            nibbles,
            steps,
            mins,
        }
    }

    /// Output rows (the matrix's n).
    pub fn rows(&self) -> usize {
        self.nibbles.len() * 2 / self.k.max(1)
    }

    /// The weights the blocks hold, row after row.
    pub fn dequantize(&self) -> Vec<f32> {
        let mut w = Vec::with_capacity(self.nibbles.len() * 2);
        for (b, bytes) in self.nibbles.chunks_exact(BLOCK / 2).enumerate() {
            let (d, m) = (self.steps[b], self.mins[b]);
            w.extend(bytes.iter().map(|q| f32::from(q & 15) * d + m));
            w.extend(bytes.iter().map(|q| f32::from(q >> 4) * d + m));
        }
        w
    }

    /// `out (m × n) = x (m × k) · Wᵀ`, each row of `x` quantised to q8_0 first.
    pub fn matmul(&self, x: &[f32], out: &mut [f32]) {
        let quantized = Quantized::new(x);
        let input = quantized.input();
        q8::by_weight_row(self.rows(), x.len() / self.k, out, |r, row_out| {
            dot_rows(&self.row(r), &input, row_out);
        });
    }

    /// Weight row r's blocks.
    fn row(&self, r: usize) -> Row<'_> {
        let (k, nb) = (self.k, self.k / BLOCK);
        Row {
            nibbles: &self.nibbles[r * k / 2..(r + 1) * k / 2],
            steps: &self.steps[r * nb..(r + 1) * nb],
            mins: &self.mins[r * nb..(r + 1) * nb],
        }
    }
}

/// One weight row's blocks.
struct Row<'a> {
    nibbles: &'a [u8],
    steps: &'a [f32],
    mins: &'a [f32],
}

/// The input rows, q8_0: values, scales and each block's sum `s·Σ p`.
struct Input<'a> {
    xq: &'a [i8],
    xs: &'a [f32],
    sums: &'a [f32],
}

/// [`Input`]'s arrays, owned.
struct Quantized {
    xq: Vec<i8>,
    xs: Vec<f32>,
    sums: Vec<f32>,
}

impl Quantized {
    /// Rows `x` (whole blocks) quantised as q8_0, with their blocks' sums.
    fn new(x: &[f32]) -> Quantized {
        let mut xq = vec![0i8; x.len()];
        let mut xs = vec![0.0f32; x.len() / BLOCK];
        q8::quantize(x, &mut xq, &mut xs);
        let sums = xq
            .chunks_exact(BLOCK)
            .zip(&xs)
            .map(|(p, s)| p.iter().map(|v| i32::from(*v)).sum::<i32>() as f32 * s)
            .collect();
        Quantized { xq, xs, sums }
    }

    fn input(&self) -> Input<'_> {
        Input {
            xq: &self.xq,
            xs: &self.xs,
            sums: &self.sums,
        }
    }
}

/// `out[i] = w · x_i` for one weight row against every input row.
fn dot_rows(w: &Row<'_>, x: &Input<'_>, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if let Some(simd) = pulp::x86::V3::try_new() {
        return pulp::Simd::vectorize(simd, avx2::DotRows { simd, w, x, out });
    }
    dot_rows_scalar(w, x, out);
}

/// The minima's share of every product, `Σ m·s·Σ p` over the blocks.
fn min_terms(w: &Row<'_>, sums: &[f32]) -> f32 {
    w.mins.iter().zip(sums).map(|(m, s)| m * s).sum()
}

/// [`dot_rows`] without SIMD: per block the integer sum, times both scales, plus the minima's.
fn dot_rows_scalar(w: &Row<'_>, x: &Input<'_>, out: &mut [f32]) {
    let nb = w.steps.len();
    let k = nb * BLOCK;
    for (i, o) in out.iter_mut().enumerate() {
        let (p, s) = (&x.xq[i * k..(i + 1) * k], &x.xs[i * nb..(i + 1) * nb]);
        let mut total = 0.0f32;
        for (b, (bytes, pb)) in w
            .nibbles
            .chunks_exact(BLOCK / 2)
            .zip(p.chunks_exact(BLOCK))
            .enumerate()
        {
            let (lo, hi) = pb.split_at(BLOCK / 2);
            let sum: i32 = bytes
                .iter()
                .zip(lo.iter().zip(hi))
                .map(|(q, (a, c))| {
                    i32::from(q & 15) * i32::from(*a) + i32::from(q >> 4) * i32::from(*c)
                })
                .sum();
            total += sum as f32 * (w.steps[b] * s[b]);
        }
        *o = total + min_terms(w, &x.sums[i * nb..(i + 1) * nb]);
    }
}

/// The AVX2 kernel, through pulp's safe wrappers of the intrinsics (the workspace forbids
/// unsafe code): compiled with AVX2 and FMA inside `V3::vectorize`.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use pulp::bytemuck;
    use pulp::x86::V3;
    use std::arch::x86_64::{__m128i, __m256};

    use super::super::kernels::dot;
    use super::super::q8::avx2::{in_groups, sum, GROUP};
    use super::{Input, Row, BLOCK};

    /// [`super::dot_rows`] on AVX2: a block's 16 bytes spread to 32 unsigned steps (low
    /// halves, then high halves: the weights' order), which `maddubs` multiplies by the signed
    /// inputs; 15 · 127 · 2 stays within 16 bits.
    pub(super) struct DotRows<'a> {
        pub simd: V3,
        pub w: &'a Row<'a>,
        pub x: &'a Input<'a>,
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

    /// Input rows `first..first + G` against the weight row.
    #[inline(always)]
    fn group<const G: usize>(d: &DotRows<'_>, first: usize, out: &mut [f32; G]) {
        let simd = d.simd;
        let nb = d.w.steps.len();
        let k = nb * BLOCK;
        let ones = simd.avx._mm256_set1_epi16(1);
        let low = simd.avx._mm256_set1_epi8(15);
        let mut acc: [__m256; G] = [simd.avx._mm256_setzero_ps(); G];
        let rows: [&[i8]; G] =
            std::array::from_fn(|g| &d.x.xq[(first + g) * k..(first + g + 1) * k]);
        let scales: [&[f32]; G] =
            std::array::from_fn(|g| &d.x.xs[(first + g) * nb..(first + g + 1) * nb]);
        for (b, (bytes, &step)) in
            d.w.nibbles
                .chunks_exact(BLOCK / 2)
                .zip(d.w.steps)
                .enumerate()
        {
            let packed: __m128i = bytemuck::pod_read_unaligned(bytes);
            let high = simd.sse2._mm_srli_epi16::<4>(packed);
            let w = simd
                .avx2
                ._mm256_and_si256(simd.avx._mm256_set_m128i(high, packed), low);
            for g in 0..G {
                let x = bytemuck::pod_read_unaligned(bytemuck::cast_slice(
                    &rows[g][b * BLOCK..(b + 1) * BLOCK],
                ));
                let pairs = simd.avx2._mm256_maddubs_epi16(w, x);
                let sums = simd
                    .avx
                    ._mm256_cvtepi32_ps(simd.avx2._mm256_madd_epi16(pairs, ones));
                let scale = simd.avx._mm256_set1_ps(step * scales[g][b]);
                acc[g] = simd.fma._mm256_fmadd_ps(sums, scale, acc[g]);
            }
        }
        for (g, (o, a)) in out.iter_mut().zip(acc).enumerate() {
            // The minima's share in vectors too: added one by one, its chain of dependent
            // additions took as long as the blocks' products.
            let at = (first + g) * nb;
            *o = sum(simd, a) + dot(simd, d.w.mins, &d.x.sums[at..at + nb]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::quantized::k_quants::{BlockQ4_1, BlockQ8_1, GgmlType};

    /// q8_0's test values moved off centre, so that a block's minimum is not minus its maximum.
    fn values(n: usize, seed: u64) -> Vec<f32> {
        let centred = super::super::q8::tests::values(n, seed);
        centred.into_iter().map(|v| v + 0.3).collect()
    }

    /// Weights that candle quantised to Q4_1 and dequantised (as the GGUF loader reads a Q4_1
    /// file) come back from these blocks unchanged, value for value; and fresh weights are
    /// quantised to the blocks candle makes of them.
    #[test]
    fn a_q4_1_files_weights_come_back_exactly() {
        let (n, k) = (40, 96);
        let w = values(n * k, 3);
        let mut blocks = vec![BlockQ4_1::zeros(); n * k / BLOCK];
        BlockQ4_1::from_float(&w, &mut blocks);
        let mut file = vec![0.0; n * k];
        BlockQ4_1::to_float(&blocks, &mut file);
        assert_eq!(Q4Rows::new(&w, k).dequantize(), file);
        let again = Q4Rows::new(&file, k);
        assert_eq!(again.dequantize(), file);
        assert_eq!(again.rows(), n);
    }

    /// Every product equals candle's Q4_1 dot product of the same rows (against its q8_1 copy
    /// of the input, whose block sums are rounded to f16, hence the tolerance), for passes of 1
    /// to 9 input rows, on the AVX2 path and the scalar one; and it is the f32 product of the
    /// blocks' weights within the inputs' rounding.
    #[test]
    fn products_match_candles_q4_1_dot_products() {
        // Candle's Q4_1 dot product takes blocks in pairs (it asserts so in debug builds).
        let (n, k) = (70, 128);
        let nb = k / BLOCK;
        let w = values(n * k, 1);
        let q = Q4Rows::new(&w, k);
        let held = q.dequantize();
        let mut wb = vec![BlockQ4_1::zeros(); n * k / BLOCK];
        BlockQ4_1::from_float(&w, &mut wb);
        for m in [1usize, 2, 4, 5, 9] {
            let x = values(m * k, 10 + m as u64);
            let mut out = vec![0.0; m * n];
            q.matmul(&x, &mut out);
            let mut xb = vec![BlockQ8_1::zeros(); m * k / BLOCK];
            BlockQ8_1::from_float(&x, &mut xb);
            let quantized = Quantized::new(&x);
            let input = quantized.input();
            for i in 0..m {
                for r in 0..n {
                    let want =
                        BlockQ4_1::vec_dot(k, &wb[r * nb..(r + 1) * nb], &xb[i * nb..(i + 1) * nb]);
                    let got = out[i * n + r];
                    let (wr, xr) = (&held[r * k..(r + 1) * k], &x[i * k..(i + 1) * k]);
                    let magnitude: f32 = wr.iter().zip(xr).map(|(a, b)| (a * b).abs()).sum();
                    assert!(
                        (got - want).abs() <= 2e-3 * magnitude.max(1.0),
                        "{m} {i} {r}: {got} against candle's {want}"
                    );
                    let mut scalar = [0.0];
                    let one = Input {
                        xq: &input.xq[i * k..(i + 1) * k],
                        xs: &input.xs[i * nb..(i + 1) * nb],
                        sums: &input.sums[i * nb..(i + 1) * nb],
                    };
                    dot_rows_scalar(&q.row(r), &one, &mut scalar);
                    assert!(
                        (scalar[0] - got).abs() <= 1e-4 * magnitude.max(1.0),
                        "scalar {m} {i} {r}: {} against {got}",
                        scalar[0]
                    );
                    // The input's rounding moves each value by at most half its block's step
                    // (largest magnitude over 127): the blocks' f32 product is within that.
                    let exact: f32 = wr.iter().zip(xr).map(|(a, b)| a * b).sum();
                    let bound: f32 = wr
                        .chunks(BLOCK)
                        .zip(xr.chunks(BLOCK))
                        .map(|(a, b)| {
                            let e = b.iter().fold(0.0f32, |m, v| m.max(v.abs())) / 127.0 / 2.0;
                            // f16 scales add up to 127 · 2⁻¹¹ of a step: 0.062, of the half step 0.124.
                            a.iter().map(|p| p.abs() * e * 1.13).sum::<f32>()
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
