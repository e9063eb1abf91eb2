//! The one error type of the `envs` crate.
//!
//! A failed action is not an error (see [`crate::ActionFailure`]); these are bad input and misuse.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// A bundled file that no lookup rule found (`envs::bundled`).
    #[error("no {what} found (looked in {searched}); {hint}")]
    NotBundled {
        what: &'static str,
        searched: String,
        hint: String,
    },
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Malformed JSON; `item` names the line or the trajectory.
    #[error("{path}: {item}: invalid JSON: {source}")]
    Json {
        path: PathBuf,
        item: String,
        #[source]
        source: serde_json::Error,
    },
    /// Well-formed data that breaks a rule the simulator relies on.
    #[error("{file}: {item}: {message}")]
    Data {
        file: String,
        item: String,
        message: String,
    },
    #[error("{task}: unknown object type {object_type:?} (in {object_id:?})")]
    UnknownObjectType {
        task: String,
        object_type: String,
        object_id: String,
    },
    #[error("{task}: no layout for floor plan {floor_plan:?} in the layouts file")]
    MissingLayout { task: String, floor_plan: String },
    #[error("{task}: step {step}: cannot convert expert action {action:?}: {message}")]
    ExpertAction {
        task: String,
        step: usize,
        action: String,
        message: String,
    },
    #[error("the environment was stepped before reset")]
    NotReset,
    /// An external backend (AI2-THOR through the bridge) broke: it died, hung, or answered
    /// something unreadable. The evaluation records the episode as failed with this reason.
    #[error("{backend}: {message}")]
    Backend { backend: String, message: String },
}

pub type Result<T, E = EnvError> = std::result::Result<T, E>;
