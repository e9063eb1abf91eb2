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
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A data or cache file that does not hold what it should.
    #[error("{path}: {message}")]
    Data { path: PathBuf, message: String },
    /// Inputs that do not fit together; the message names them.
    #[error("{0}")]
    Invalid(String),
    /// What was being done when `source` failed (a checkpoint being loaded, say).
    #[error("{context}: {source}")]
    Context {
        context: String,
        #[source]
        source: Box<PlannerError>,
    },
}

/// [`PlannerError::Context`] on any planner result: `.in_context(|| format!("loading {dir}"))`.
pub trait InContext<T> {
    fn in_context(self, context: impl FnOnce() -> String) -> Result<T>;
}

impl<T, E: Into<PlannerError>> InContext<T> for std::result::Result<T, E> {
    fn in_context(self, context: impl FnOnce() -> String) -> Result<T> {
        self.map_err(|e| PlannerError::Context {
            context: context(),
            source: Box::new(e.into()),
        })
    }
}

impl PlannerError {
    /// A read or write of `path` that failed.
    pub fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> PlannerError + '_ {
        move |source| PlannerError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    /// A write of `path` that failed.
    pub fn write(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> PlannerError + '_ {
        move |source| PlannerError::Write {
            path: path.to_path_buf(),
            source,
        }
    }

    /// `path` holds something it should not.
    pub fn data(path: &std::path::Path, message: impl std::fmt::Display) -> PlannerError {
        PlannerError::Data {
            path: path.to_path_buf(),
            message: message.to_string(),
        }
    }
}

pub type Result<T, E = PlannerError> = std::result::Result<T, E>;
