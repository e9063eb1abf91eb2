//! `python_bridge`: scene-llm and AI2-THOR.
#![recursion_limit = "256"]
//!
//! - [`standin`] + [`wire`] (always built): the built-in simulator as the Unity side of
//!   AI2-THOR's wire protocol, so the unmodified `ai2thor` Python client drives it as if it were
//!   Unity (the `thor-standin` binary, launched as `local_executable_path`).
//! - `thor` (feature `thor`): an [`envs::Env`] backed by `ai2thor.controller.Controller`
//!   through an embedded Python interpreter (pyo3).

pub mod error;
pub mod standin;
#[cfg(feature = "thor")]
pub mod thor;
pub mod wire;

use std::path::{Path, PathBuf};

pub use error::{BridgeError, Result};

/// The bundled ALFRED data (`data/alfred`), overridable with `SCENE_LLM_DATA`.
pub fn default_data_dir() -> PathBuf {
    std::env::var_os("SCENE_LLM_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/alfred"))
}
