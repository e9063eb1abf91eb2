//! `envs`: what every ALFRED backend shares — the 12 low-level actions, poses, object state, the
//! [`Env`] trait — plus ALFRED's data, goal conditions and metrics, and the built-in simulator
//! that rebuilds each ALFRED scene from the episode's own trajectory and its floor plan's layout.

pub mod action;
pub mod alfred;
pub mod bundled;
pub mod classes;
pub mod env;
pub mod error;
pub mod files;
pub mod geometry;
pub mod object;
pub mod observation;
pub mod render;
pub mod sim;
pub mod sync;

pub use action::Action;
pub use env::{ActionFailure, Env, StepOutcome};
pub use error::{EnvError, Result};
pub use geometry::Pose;
pub use object::{ObjectId, ObjectState, WorldState};
pub use observation::{Instance, Observation};
pub use sim::Simulator;
