//! A projection that starts where the language model's words are: a voxel whose semantic
//! part is one class's table row is projected onto the LLM's mean input embedding of that
//! class's phrase (" butter knife"), and a mixture of classes onto the same mixture of
//! embeddings.
//!
//! Why: from the usual small random initialisation, SmolLM2's projection learnt one fixed soft
//! prompt, nearly the same vector for every voxel (`scripts/projection_spread.py`; BENCHMARKS.md),
//! and its "I saw" came from the language prior. Started on the words, each token already says
//! its class to the frozen model.
//!
//! How: the ridge fit `u = s·Sᵀ(SSᵀ + λI)⁻¹` turns a semantic vector `s` into class coordinates
//! (one-hot for a table row). Each coordinate takes a pair of hidden units, `+u` and `−u`; as
//! `GELU(x) − GELU(−x) = x` (candle's tanh form too), the second layer's columns `+e_c` and
//! `−e_c` give back `Σ u_c·e_c` exactly, with no bias and no offset common to every token. A base
//! too narrow for a pair per class (a test's random Llama) gets the best map of rank `hidden / 2`. The remaining hidden units keep
//! their random first-layer rows (colour and position reach the output through them once
//! training moves their zero second-layer columns).

use nalgebra::DMatrix;

use crate::error::{PlannerError, Result};

/// The ridge of the class-coordinate fit, against a Gram matrix of unit-norm rows.
pub const RIDGE: f64 = 1e-3;

/// The two layers' weights, candle's (out, in) row-major layout.
#[derive(Clone, Debug, PartialEq)]
pub struct WordAlignedWeights {
    /// (hidden, feature_dim): rows `2j` and `2j + 1` are `±` coordinate `j`.
    pub fc1: Vec<f32>,
    /// (hidden, hidden): columns `2j` and `2j + 1` are `±` coordinate `j`'s output.
    pub fc2: Vec<f32>,
    /// Coordinates used: the number of classes, or `hidden / 2` where the base is too narrow
    /// for one pair per class (then the best map of that rank, by the SVD).
    pub rank: usize,
    /// Largest distance, over the table's rows, between a row's projection and its target,
    /// over the target's norm (the ridge's price, about `RIDGE` for well-separated rows, and
    /// the rank's where it is cut).
    pub worst_relative_error: f64,
}

/// Fit on `classes` (C rows of `dim` semantic values) and `targets` (C rows of `hidden`
/// embedding values). `fc1` gives the first layer's current weights (hidden × feature_dim);
/// the rows it does not overwrite stay. Needs `dim ≤ feature_dim`.
pub fn fit(
    classes: &[f32],
    targets: &[f32],
    dim: usize,
    feature_dim: usize,
    hidden: usize,
    fc1: &[f32],
) -> Result<WordAlignedWeights> {
    let bad = |message: String| PlannerError::Table {
        path: "<projection word init>".into(),
        message,
    };
    let c = classes.len() / dim.max(1);
    if dim == 0 || c == 0 || classes.len() != c * dim || targets.len() != c * hidden {
        return Err(bad(format!(
            "{} semantic values for {dim} dims and {} target values for {hidden} dims do not \
             make whole rows of the same classes",
            classes.len(),
            targets.len()
        )));
    }
    if dim > feature_dim || hidden < 2 || fc1.len() != hidden * feature_dim {
        return Err(bad(format!(
            "{dim} semantic dims need a feature of at least that many and two hidden units; \
             the projection has {hidden} hidden units over {feature_dim} features"
        )));
    }
    let s = DMatrix::from_row_iterator(c, dim, classes.iter().map(|&v| f64::from(v)));
    let e = DMatrix::from_row_iterator(c, hidden, targets.iter().map(|&v| f64::from(v)));
    let gram = &s * s.transpose() + DMatrix::identity(c, c) * RIDGE;
    let chol = gram.cholesky().ok_or_else(|| {
        bad("the semantic rows' Gram matrix is not positive definite".to_string())
    })?;
    // Sᵀ(SSᵀ + λI)⁻¹, dim × C: column c reads class c's coordinate off a semantic vector.
    let reader = s.transpose() * chol.inverse();
    // Coordinates (dim × k) and their outputs (k × hidden): one per class where it fits,
    // else the largest singular directions of the whole map.
    let (coords, outputs) = if 2 * c <= hidden {
        (reader, e.clone())
    } else {
        let k = hidden / 2;
        let svd = (&reader * &e).svd(true, true);
        let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
            return Err(bad("the SVD of the class map failed".to_string()));
        };
        // nalgebra sorts singular values in decreasing order.
        let scaled = u.columns(0, k) * DMatrix::from_diagonal(&svd.singular_values.rows(0, k));
        (scaled, v_t.rows(0, k).into_owned())
    };
    let rank = coords.ncols();
    let mut w1 = fc1.to_vec();
    for j in 0..rank {
        for (sign, unit) in [(1.0, 2 * j), (-1.0, 2 * j + 1)] {
            let row = &mut w1[unit * feature_dim..(unit + 1) * feature_dim];
            row.fill(0.0);
            for (i, r) in row.iter_mut().take(dim).enumerate() {
                *r = (sign * coords[(i, j)]) as f32;
            }
        }
    }
    let mut w2 = vec![0.0f32; hidden * hidden];
    for j in 0..rank {
        for out in 0..hidden {
            let v = outputs[(j, out)] as f32;
            w2[out * hidden + 2 * j] = v;
            w2[out * hidden + 2 * j + 1] = -v;
        }
    }
    // What the layers give a table row, in closed form: S·coords·outputs.
    let fitted = &s * &coords * &outputs;
    let worst_relative_error = (0..c)
        .map(|k| (fitted.row(k) - e.row(k)).norm() / e.row(k).norm().max(1e-12))
        .fold(0.0, f64::max);
    Ok(WordAlignedWeights {
        fc1: w1,
        fc2: w2,
        rank,
        worst_relative_error,
    })
}
