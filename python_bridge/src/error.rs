//! The one error type of the `python_bridge` crate.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    /// A message on the wire that breaks AI2-THOR's framing.
    #[error("malformed wire message: {0}")]
    Wire(String),
    #[error("cannot encode metadata as msgpack: {0}")]
    Msgpack(#[from] rmp_serde::encode::Error),
    #[error(transparent)]
    Env(#[from] envs::EnvError),
    /// The stand-in was launched without what AI2-THOR's client passes to Unity.
    #[error("launch: {0}")]
    Launch(String),
    /// The ai2thor package is missing or of a version the bridge does not speak.
    #[error("AI2-THOR unavailable: {0}")]
    Unavailable(String),
    /// A Python exception from the ai2thor client, with its type and message.
    #[error("ai2thor raised {kind}: {message}")]
    Python { kind: String, message: String },
    /// An Event whose metadata or frames are not what AI2-THOR sends.
    #[error("unexpected AI2-THOR event: {0}")]
    Event(String),
    #[error("{path}: {message}")]
    Config { path: PathBuf, message: String },
}

pub type Result<T, E = BridgeError> = std::result::Result<T, E>;
