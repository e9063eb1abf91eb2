//! A checkpoint folder: step folders written whole, and `latest`, switched atomically to the
//! last complete one. A kill at any point leaves `latest` naming a complete set.

use std::path::{Path, PathBuf};

use crate::error::{PlannerError, Result};
use crate::train::TrainState;

/// The folder of a checkpoint that holds its LoRA adapter, in PEFT's layout.
pub const ADAPTER: &str = "adapter";
/// The file of a checkpoint folder that names its current step folder.
pub const LATEST: &str = "latest";
/// Step folders are `step-` and the step, seven digits.
const STEP_PREFIX: &str = "step-";

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> PlannerError {
    let path = path.to_path_buf();
    move |source| PlannerError::Io { path, source }
}

/// Whether `dir` holds a checkpoint (step folders and `latest`, or a flat one).
pub fn exists(dir: &Path) -> bool {
    dir.join(LATEST).exists() || dir.join("state.json").exists()
}

/// The folder whose files make `dir`'s checkpoint: the step folder that `dir/latest` names, or
/// `dir` itself for a flat checkpoint (the bundled one, older runs).
pub fn files(dir: &Path) -> Result<PathBuf> {
    let latest = dir.join(LATEST);
    if !latest.exists() {
        return Ok(dir.to_path_buf());
    }
    let name = std::fs::read_to_string(&latest).map_err(io(&latest))?;
    let name = name.trim();
    let at = dir.join(name);
    if !name.starts_with(STEP_PREFIX) || name.contains(['/', '\\']) || !at.is_dir() {
        return Err(PlannerError::Table {
            path: latest,
            message: format!("names {name:?}, which is not a step folder beside it"),
        });
    }
    Ok(at)
}

/// A checkpoint's `state.json`, checked, without its weights.
pub fn read_state(dir: &Path) -> Result<TrainState> {
    state_in(&files(dir)?)
}

/// The `state.json` of the checkpoint files in `files` ([`files`]'s folder), checked: a reader
/// of the weights too resolves `latest` once, so a save between two reads cannot pair one
/// step's state with another's weights.
pub fn state_in(files: &Path) -> Result<TrainState> {
    let state_path = files.join("state.json");
    let text = std::fs::read_to_string(&state_path).map_err(io(&state_path))?;
    let state: TrainState = serde_json::from_str(&text).map_err(|e| PlannerError::Table {
        path: state_path.clone(),
        message: e.to_string(),
    })?;
    state
        .card
        .validate()
        .map_err(|message| PlannerError::Table {
            path: state_path,
            message,
        })?;
    Ok(state)
}

/// Write step `step`'s set: `write` fills a new folder `dir/step-NNNNNNN`, its files are
/// synced, `dir/latest` is switched to it, and all but the last two step folders are removed.
pub fn save_set(dir: &Path, step: usize, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let name = format!("{STEP_PREFIX}{step:07}");
    let at = dir.join(&name);
    if at.exists() {
        // Left by a kill during a save of this same step: not named by `latest`.
        std::fs::remove_dir_all(&at).map_err(io(&at))?;
    }
    std::fs::create_dir_all(&at).map_err(io(&at))?;
    write(&at)?;
    for folder in [at.join(ADAPTER), at.clone()] {
        if !folder.is_dir() {
            continue;
        }
        for entry in std::fs::read_dir(&folder).map_err(io(&folder))? {
            let path = entry.map_err(io(&folder))?.path();
            if path.is_file() {
                std::fs::File::open(&path)
                    .and_then(|f| f.sync_all())
                    .map_err(io(&path))?;
            }
        }
        envs::files::sync_dir(&folder).map_err(io(&folder))?;
    }
    let latest = dir.join(LATEST);
    envs::files::write_atomic(&latest, name.as_bytes()).map_err(io(&latest))?;
    // Keep this set and the one before it.
    let mut steps: Vec<(usize, PathBuf)> = std::fs::read_dir(dir)
        .map_err(io(dir))?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let n = e
                .file_name()
                .to_str()?
                .strip_prefix(STEP_PREFIX)?
                .parse()
                .ok()?;
            Some((n, e.path()))
        })
        .collect();
    steps.sort();
    let keep_from = steps.iter().rposition(|(n, _)| *n < step).unwrap_or(0);
    for (n, path) in &steps[..keep_from] {
        if *n != step {
            std::fs::remove_dir_all(path).map_err(io(path))?;
        }
    }
    Ok(())
}
