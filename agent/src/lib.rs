//! `agent`: what users run on top of `envs` and `planner` — the Scene-LLM loop, the low-level
//! controller, ALFRED evaluation, static planning, episode logs and their replay, the expert
//! replay and the viewer. ARCHITECTURE.md has a line per module.

pub mod backend;
pub mod controller;
pub mod data;
pub mod episode;
pub mod episode_log;
pub mod eval;
pub mod files;
pub mod http;
pub mod interrupt;
pub mod live;
pub mod loss_chart;
pub mod metrics;
pub mod pictures;
pub mod planning;
pub mod replay;
pub mod static_plan;
pub mod viewer;
