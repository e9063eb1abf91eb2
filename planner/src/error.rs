//! The one error type of the `planner` crate.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum PlannerError {
    #[error("voxel resolution must be a positive number of metres, got {0}")]
    Resolution(f32),
    #[error("the frame has no valid depth pixel (all {pixels} are holes, NaN or out of range)")]
    EmptyFrame { pixels: usize },
    #[error("frame buffers disagree: {width}×{height} needs {expected} values, {field} has {got}")]
    FrameShape {
        width: usize,
        height: usize,
        expected: usize,
        field: &'static str,
        got: usize,
    },
    #[error("class {class:?} (instance {instance}) is not in the semantic table {table}")]
    UnknownClass {
        class: String,
        instance: u32,
        table: String,
    },
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Table { path: PathBuf, message: String },
    #[error("model: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("tokenizer {path}: {message}")]
    Tokenizer { path: PathBuf, message: String },
    #[error("simulator: {0}")]
    Env(#[from] envs::EnvError),
}

pub type Result<T, E = PlannerError> = std::result::Result<T, E>;
