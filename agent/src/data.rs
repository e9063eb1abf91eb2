//! Where the bundled ALFRED files live, and loading the run-time ones.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use envs::alfred::{Constants, Layouts};

/// The project's bundled data folder (`data/alfred`), overridable with `SCENE_LLM_DATA`.
pub fn default_dir() -> PathBuf {
    envs::alfred::default_data_dir()
}

/// The bundled valid_seen trajectories.
pub fn default_trajectories() -> PathBuf {
    default_dir().join("valid_seen.jsonl.gz")
}

/// The bundled Scene-LLM checkpoint (`data/model`), overridable with `SCENE_LLM_MODEL`.
pub fn default_checkpoint() -> PathBuf {
    std::env::var_os("SCENE_LLM_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/model"))
}

/// Layouts and constants, which every simulated episode needs.
pub struct StaticData {
    pub layouts: Arc<Layouts>,
    pub constants: Arc<Constants>,
}

impl StaticData {
    pub fn load(dir: &Path) -> envs::Result<StaticData> {
        Ok(StaticData {
            layouts: Arc::new(Layouts::load(&dir.join("layouts.json.gz"))?),
            constants: Arc::new(Constants::load(&dir.join("constants.json"))?),
        })
    }
}

/// The one trajectory in `path` whose task name is `name` or contains it; none or several is an
/// error that says so (with examples).
pub fn find_trajectory(path: &Path, name: &str) -> anyhow::Result<envs::alfred::Trajectory> {
    use anyhow::Context;
    let records =
        envs::alfred::read_records(path).with_context(|| format!("reading {}", path.display()))?;
    let mut matches = Vec::new();
    for record in &records {
        let t = record.parse()?;
        if t.task == name || t.task.contains(name) {
            matches.push(t);
        }
    }
    match matches.len() {
        1 => Ok(matches.remove(0)),
        0 => anyhow::bail!("no trajectory in {} matches {name:?}", path.display()),
        n => anyhow::bail!(
            "{n} trajectories in {} match {name:?}, e.g. {}; give more of the name",
            path.display(),
            matches
                .iter()
                .take(3)
                .map(|t| t.task.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}
