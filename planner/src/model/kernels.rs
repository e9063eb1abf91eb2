//! The arithmetic of f32 inference on plain slices, for [`super::rows::RowDecoder`], written
//! with `pulp`'s SIMD types so that each instruction set it dispatches to at run time (AVX2 and
//! FMA where the CPU has them) gets vector code without unsafe code here. A dot product runs
//! over its length in two vector accumulators (fused multiply-add) added in a fixed order, then
//! the scalar tail.

use pulp::Simd;

/// The end of every dot product: the two accumulators added, reduced across lanes, then the
/// scalar tail in order.
#[inline(always)]
fn finish<S: Simd>(simd: S, a: S::f32s, b: S::f32s, xt: &[f32], wt: &[f32]) -> f32 {
    let mut total = simd.reduce_sum_f32s(simd.add_f32s(a, b));
    for (x, w) in xt.iter().zip(wt) {
        total = x.mul_add(*w, total);
    }
    total
}

/// `x · y` over the length of `x` (`y` at least as long): two vector accumulators take
/// alternate vectors (an odd last one goes to the first), then [`finish`].
#[inline(always)]
pub fn dot<S: Simd>(simd: S, x: &[f32], y: &[f32]) -> f32 {
    let (xv, xt) = S::as_simd_f32s(x);
    let (yv, yt) = S::as_simd_f32s(&y[..x.len()]);
    let zero = simd.splat_f32s(0.0);
    let (mut a, mut b) = (zero, zero);
    for (xc, yc) in xv.chunks_exact(2).zip(yv.chunks_exact(2)) {
        a = simd.mul_add_f32s(xc[0], yc[0], a);
        b = simd.mul_add_f32s(xc[1], yc[1], b);
    }
    if xv.len() % 2 == 1 {
        if let (Some(xl), Some(yl)) = (xv.last(), yv.last()) {
            a = simd.mul_add_f32s(*xl, *yl, a);
        }
    }
    finish(simd, a, b, xt, yt)
}

/// `out (m × n) = x (m × k) · wᵀ` for a row-major `w` (n × k): each output a [`dot`] of a row of
/// `x` with a row of `w`, one weight row after another (a pass's weights do not fit the caches,
/// and one stream is prefetched best: four rows read side by side ran at a quarter of the
/// speed). `x.len()` and `w.len()` are multiples of `k`, and `out` holds m × n values (the
/// callers' shapes).
#[inline(always)]
pub fn matmul_t<S: Simd>(simd: S, x: &[f32], w: &[f32], k: usize, out: &mut [f32]) {
    debug_assert!(k > 0 && x.len().is_multiple_of(k) && w.len().is_multiple_of(k));
    let n = w.len() / k;
    debug_assert_eq!(out.len(), (x.len() / k) * n);
    for (xi, oi) in x.chunks_exact(k).zip(out.chunks_exact_mut(n)) {
        for (o, wj) in oi.iter_mut().zip(w.chunks_exact(k)) {
            *o = dot(simd, xi, wj);
        }
    }
}

/// `out += p · v` elementwise (attention's weighted sum of values, one position at a time).
#[inline(always)]
pub fn add_scaled<S: Simd>(simd: S, out: &mut [f32], p: f32, v: &[f32]) {
    let v = &v[..out.len()];
    let (ov, ot) = S::as_mut_simd_f32s(out);
    let (vv, vt) = S::as_simd_f32s(v);
    let ps = simd.splat_f32s(p);
    for (o, x) in ov.iter_mut().zip(vv) {
        *o = simd.mul_add_f32s(ps, *x, *o);
    }
    for (o, x) in ot.iter_mut().zip(vt) {
        *o = p.mul_add(*x, *o);
    }
}

/// RMSNorm of every row of `x` (width `weight.len()`) into `out`: `x / √(mean(x²) + ε) · w`.
#[inline(always)]
pub fn rms_norm<S: Simd>(simd: S, x: &[f32], weight: &[f32], eps: f32, out: &mut [f32]) {
    let h = weight.len();
    for (xr, or) in x.chunks_exact(h).zip(out.chunks_exact_mut(h)) {
        let mean = dot(simd, xr, xr) / h as f32;
        let scale = 1.0 / (mean + eps).sqrt();
        for ((o, v), w) in or.iter_mut().zip(xr).zip(weight) {
            *o = v * scale * w;
        }
    }
}

/// Rotary position embedding of one head's vector `x` (width 2·`cos.len()`) in place: Hugging
/// Face's halves (`x[i]` with `x[i + d/2]`), or GGUF's interleaved pairs (`x[2i]` with `x[2i+1]`).
#[inline(always)]
pub fn rope(x: &mut [f32], cos: &[f32], sin: &[f32], interleaved: bool) {
    let half = cos.len();
    for i in 0..half {
        let (a, b) = if interleaved {
            (2 * i, 2 * i + 1)
        } else {
            (i, i + half)
        };
        let (xa, xb) = (x[a], x[b]);
        x[a] = xa * cos[i] - xb * sin[i];
        x[b] = xa * sin[i] + xb * cos[i];
    }
}

/// Softmax of `x` in place (the maximum subtracted first).
#[inline(always)]
pub fn softmax(x: &mut [f32]) {
    let max = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0f32;
    for v in x.iter_mut() {
        *v = (*v - max).exp();
        sum += *v;
    }
    let inv = 1.0 / sum;
    for v in x.iter_mut() {
        *v *= inv;
    }
}

/// SwiGLU's gate: `silu(gate) · up` into `gate`.
#[inline(always)]
pub fn silu_mul(gate: &mut [f32], up: &[f32]) {
    for (g, u) in gate.iter_mut().zip(up) {
        *g = *g / (1.0 + (-*g).exp()) * u;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// [`matmul_t`] on the best instruction set this CPU has.
    fn matmul(x: &[f32], w: &[f32], k: usize, out: &mut [f32]) {
        struct Op<'a>(&'a [f32], &'a [f32], usize, &'a mut [f32]);
        impl pulp::WithSimd for Op<'_> {
            type Output = ();
            #[inline(always)]
            fn with_simd<S: Simd>(self, simd: S) {
                matmul_t(simd, self.0, self.1, self.2, self.3)
            }
        }
        pulp::Arch::new().dispatch(Op(x, w, k, out))
    }

    /// Worked by hand: [1 2 3; 4 5 6] · [1 0 1; 0 1 0]ᵀ = [4 2; 10 5].
    #[test]
    fn matmul_by_hand() {
        let x = [1., 2., 3., 4., 5., 6.];
        let w = [1., 0., 1., 0., 1., 0.];
        let mut out = [0f32; 4];
        matmul(&x, &w, 3, &mut out);
        assert_eq!(out, [4., 2., 10., 5.]);
    }

    /// Against a plain f64 sum, and row for row the same as one row at a time, with lengths
    /// that leave vector and scalar tails.
    #[test]
    fn matmul_rows_do_not_depend_on_the_batch() {
        for (m, n, k) in [(5, 37, 43), (3, 9, 256), (2, 70, 77)] {
            let val = |i: usize| ((i * 7919 % 113) as f32 - 56.0) / 17.0;
            let x: Vec<f32> = (0..m * k).map(val).collect();
            let w: Vec<f32> = (0..n * k).map(|i| val(i + 3)).collect();
            let mut all = vec![0f32; m * n];
            matmul(&x, &w, k, &mut all);
            for i in 0..m {
                let mut one = vec![0f32; n];
                matmul(&x[i * k..(i + 1) * k], &w, k, &mut one);
                assert_eq!(one, all[i * n..(i + 1) * n], "row {i} of {m}×{n}×{k}");
                for j in 0..n {
                    let exact: f64 = (0..k)
                        .map(|c| f64::from(x[i * k + c]) * f64::from(w[j * k + c]))
                        .sum();
                    assert!((f64::from(one[j]) - exact).abs() < 1e-3, "({i}, {j})");
                }
            }
        }
    }

    /// RMSNorm of [3, 4] with weight [1, 2]: mean square 12.5, so [3, 8] / √12.5.
    #[test]
    fn rms_norm_by_hand() {
        let mut out = [0f32; 2];
        rms_norm(pulp::Scalar::new(), &[3., 4.], &[1., 2.], 0.0, &mut out);
        let r = 12.5f32.sqrt();
        assert!((out[0] - 3.0 / r).abs() < 1e-6 && (out[1] - 8.0 / r).abs() < 1e-6);
    }

    /// A quarter turn maps (1, 0) to (0, 1) in both layouts.
    #[test]
    fn rope_quarter_turn() {
        for interleaved in [false, true] {
            let mut x = [1., 0.];
            rope(&mut x, &[0.], &[1.], interleaved);
            assert_eq!(x, [0., 1.]);
        }
        let mut halves = [1., 2., 0., 0.];
        rope(&mut halves, &[0., 0.], &[1., 1.], false);
        assert_eq!(halves, [0., 0., 1., 2.]);
    }

    #[test]
    fn softmax_silu_and_scaled_add_by_hand() {
        let mut x = [0f32, 2f32.ln()];
        softmax(&mut x);
        assert!((x[0] - 1.0 / 3.0).abs() < 1e-6 && (x[1] - 2.0 / 3.0).abs() < 1e-6);
        let mut g = [0f32, 1.0];
        silu_mul(&mut g, &[5.0, 2.0]);
        assert_eq!(g[0], 0.0);
        assert!((g[1] - 2.0 / (1.0 + (-1f32).exp())).abs() < 1e-6);
        let mut out = vec![1f32; 11];
        add_scaled(pulp::Scalar::new(), &mut out, 2.0, &[3.0; 11]);
        assert_eq!(out, vec![7.0; 11]);
    }
}
