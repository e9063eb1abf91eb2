//! `python_bridge`: scene-llm and AI2-THOR.
//!
//! - [`standin`] + [`wire`] (always built): the built-in simulator as the Unity side of
//!   AI2-THOR's wire protocol, so the unmodified `ai2thor` Python client drives it as if it were
//!   Unity (the `thor-standin` binary, launched as `local_executable_path`).
//! - `thor` (feature `thor`): an [`envs::Env`] backed by `ai2thor.controller.Controller`
//!   through an embedded Python interpreter (pyo3).

// The object metadata is one large `json!` literal.
#![recursion_limit = "256"]

pub mod error;
pub mod standin;
#[cfg(feature = "thor")]
pub mod thor;
pub mod wire;

pub use error::{BridgeError, Result};
