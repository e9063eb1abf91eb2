//! A projection that starts where the language model's words are: a voxel whose semantic
//! part is one class's table row is projected onto the LLM's mean input embedding of that
//! class's phrase (" butter knife"), and a mixture of classes onto the same mixture of
//! embeddings.
//!
//! Why: from the usual small random initialisation, SmolLM2's stage 1 learnt one fixed soft
//! prompt (the 3D tokens' mean cosine rose from 0.32 in the features to 0.85, then 0.94 after
//! stage 2; `scripts/projection_spread.py`) and its "I saw" came from the language prior. Started
//! on the words, each token already says its class to the frozen model.
//!
//! How: the ridge fit `u = s·Sᵀ(SSᵀ + λI)⁻¹` turns a semantic vector `s` into class coordinates
//! (one-hot for a table row). Each coordinate takes a pair of hidden units, `+u` and `−u`; as
//! `GELU(x) − GELU(−x) = x`, the second layer's columns `+e_c` and `−e_c` give back `Σ u_c·e_c`
//! exactly, with no bias and no offset common to every token. The remaining hidden units keep
//! their random first-layer rows (colour and position reach the output through them once
//! training moves their zero second-layer columns).

use nalgebra::DMatrix;

use crate::error::{PlannerError, Result};

/// The ridge of the class-coordinate fit, against a Gram matrix of unit-norm rows.
pub const RIDGE: f64 = 1e-3;

/// The two layers' weights, candle's (out, in) row-major layout.
#[derive(Clone, Debug, PartialEq)]
pub struct WordAlignedWeights {
    /// (hidden, feature_dim): rows `2c` and `2c + 1` are `±` class `c`'s coordinate.
    pub fc1: Vec<f32>,
    /// (hidden, hidden): columns `2c` and `2c + 1` are `±` class `c`'s embedding.
    pub fc2: Vec<f32>,
    /// Largest distance, over the table's rows, between a row's projection and its target,
    /// over the target's norm (the ridge's price; about `RIDGE` for well-separated rows).
    pub worst_relative_error: f64,
}

/// Fit on `classes` (C rows of `dim` semantic values) and `targets` (C rows of `hidden`
/// embedding values). `fc1` gives the first layer's current weights (hidden × feature_dim);
/// the rows it does not overwrite stay. Needs `2C ≤ hidden` and `dim ≤ feature_dim`.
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
    if dim == 0 || classes.len() != c * dim || targets.len() != c * hidden {
        return Err(bad(format!(
            "{} semantic values for {dim} dims and {} target values for {hidden} dims do not \
             make whole rows of the same classes",
            classes.len(),
            targets.len()
        )));
    }
    if 2 * c > hidden || dim > feature_dim || fc1.len() != hidden * feature_dim {
        return Err(bad(format!(
            "{c} classes need {} hidden units and {dim} semantic dims a feature of at least \
             that many; the projection has {hidden} hidden units over {feature_dim} features",
            2 * c
        )));
    }
    let s = DMatrix::from_row_iterator(c, dim, classes.iter().map(|&v| f64::from(v)));
    let gram = &s * s.transpose() + DMatrix::identity(c, c) * RIDGE;
    let chol = gram.cholesky().ok_or_else(|| {
        bad("the semantic rows' Gram matrix is not positive definite".to_string())
    })?;
    // Sᵀ(SSᵀ + λI)⁻¹, dim × C: column c reads class c's coordinate off a semantic vector.
    let reader = s.transpose() * chol.inverse();
    let mut w1 = fc1.to_vec();
    for class in 0..c {
        for (sign, unit) in [(1.0, 2 * class), (-1.0, 2 * class + 1)] {
            let row = &mut w1[unit * feature_dim..(unit + 1) * feature_dim];
            row.fill(0.0);
            for (i, r) in row.iter_mut().take(dim).enumerate() {
                *r = (sign * reader[(i, class)]) as f32;
            }
        }
    }
    let mut w2 = vec![0.0f32; hidden * hidden];
    for class in 0..c {
        for out in 0..hidden {
            let e = targets[class * hidden + out];
            w2[out * hidden + 2 * class] = e;
            w2[out * hidden + 2 * class + 1] = -e;
        }
    }
    // What the layers give a table row, in closed form: (S·reader)·E.
    let coords = &s * &reader;
    let e = DMatrix::from_row_iterator(c, hidden, targets.iter().map(|&v| f64::from(v)));
    let fitted = &coords * &e;
    let worst_relative_error = (0..c)
        .map(|k| (fitted.row(k) - e.row(k)).norm() / e.row(k).norm().max(1e-12))
        .fold(0.0, f64::max);
    Ok(WordAlignedWeights {
        fc1: w1,
        fc2: w2,
        worst_relative_error,
    })
}
