//! ALFRED's data, goal conditions and metrics.

pub mod constants;
pub mod dataset;
pub mod goals;
pub mod layout;
pub mod metrics;
pub mod parameters;
pub mod plans;
pub mod sample;
pub mod trajectory;

pub use constants::Constants;
pub use dataset::{episodes, expert_actions, read_records, Episode, Record, SplitEntry, Splits};
pub use goals::{Goal, GoalProgress, TaskType};
pub use layout::{Layout, Layouts};
pub use metrics::{Budget, EpisodeScore, Limits, Metrics};
pub use parameters::{parameters_named, ParametersNamed};
pub use plans::{ground_truth_plan, plan_is_prefix, plans_match, Plan, PlanStep, StepAction};
pub use trajectory::Trajectory;

/// The project's bundled ALFRED files (`data/alfred`: valid_seen, layouts, constants),
/// overridable with `SCENE_LLM_DATA` (see [`crate::bundled`] for where else it is looked for).
pub fn default_data_dir() -> std::path::PathBuf {
    crate::bundled::ALFRED.locate().path
}

/// Read and parse a JSON file; errors name the file and `item`.
fn read_json<T: serde::de::DeserializeOwned>(
    path: &std::path::Path,
    item: &str,
) -> crate::Result<T> {
    let text = std::fs::read_to_string(path).map_err(|source| crate::EnvError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|source| crate::EnvError::Json {
        path: path.to_path_buf(),
        item: item.to_string(),
        source,
    })
}
