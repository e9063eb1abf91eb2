//! AI2-THOR's wire protocol, the Unity side: framing and the metadata/image formats.

pub mod framing;
pub mod http;
pub mod metadata;

pub use framing::{read_message, write_message, Field};
