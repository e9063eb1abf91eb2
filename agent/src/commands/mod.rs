//! The `scene-llm` commands, one module each (the flags are in `main.rs`).

pub mod demo;
pub mod eval;
pub mod learning;
pub mod paths;
pub mod render;
pub mod replay_cmd;
pub mod tasks;
pub mod view;
