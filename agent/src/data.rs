//! Where the bundled ALFRED files live, and loading the run-time ones.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use envs::alfred::{Constants, Layouts};

/// The project's bundled data folder (`data/alfred`), overridable with `SCENE_LLM_DATA`.
pub fn default_dir() -> PathBuf {
    envs::alfred::default_data_dir()
}

/// The valid_seen trajectories' file name in an ALFRED data folder.
pub const VALID_SEEN: &str = "valid_seen.jsonl.gz";

/// The bundled valid_seen trajectories.
pub fn default_trajectories() -> PathBuf {
    default_dir().join(VALID_SEEN)
}

/// The bundled Scene-LLM checkpoint (`data/model`), overridable with `SCENE_LLM_MODEL` (see
/// `envs::bundled` for where else it is looked for).
pub fn default_checkpoint() -> PathBuf {
    envs::bundled::MODEL.locate().path
}

/// `checkpoint`, or the bundled one; a missing bundle is an error that says where it was looked
/// for and which flag or variable points at one.
pub fn checkpoint_or_bundled(checkpoint: Option<&Path>) -> envs::Result<PathBuf> {
    checkpoint.map_or_else(|| envs::bundled::MODEL.require(), |p| Ok(p.to_path_buf()))
}

/// `dir` (from `--data-dir`), or the bundled ALFRED folder.
pub fn data_dir_or_bundled(dir: Option<&Path>) -> envs::Result<PathBuf> {
    dir.map_or_else(|| envs::bundled::ALFRED.require(), |p| Ok(p.to_path_buf()))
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

/// ", did you mean A, B or C?" with the task names nearest to a misspelt `name`, or nothing
/// when none is near. A name's score is its best part of the typed length (a pattern is any
/// part of a name: `demo --task` matches by substring).
pub fn suggestions(name: &str, names: &[String]) -> String {
    let typed: Vec<char> = name.chars().collect();
    let mut scored: Vec<(f64, &str)> = names
        .iter()
        .map(|n| {
            let chars: Vec<char> = n.chars().collect();
            let width = typed.len().min(chars.len());
            let best = (0..=chars.len() - width)
                .map(|start| {
                    let part: String = chars[start..start + width].iter().collect();
                    strsim::normalized_levenshtein(name, &part)
                })
                .fold(0.0, f64::max);
            (best, n.as_str())
        })
        .filter(|(score, _)| *score >= 0.6)
        .collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(b.1)));
    let mut nearest: Vec<&str> = scored.iter().map(|(_, n)| *n).collect();
    nearest.dedup();
    nearest.truncate(3);
    match nearest.as_slice() {
        [] => String::new(),
        [one] => format!(", did you mean {one}?"),
        [rest @ .., last] => format!(", did you mean {} or {last}?", rest.join(", ")),
    }
}

/// The one trajectory in `path` whose task name is `name` or contains it; none or several is an
/// error that says so (with examples).
pub fn find_trajectory(path: &Path, name: &str) -> anyhow::Result<envs::alfred::Trajectory> {
    use anyhow::Context;
    let records =
        envs::alfred::read_records(path).with_context(|| format!("reading {}", path.display()))?;
    let mut matches = Vec::new();
    let mut names = Vec::new();
    for record in &records {
        let t = record.parse()?;
        if t.task == name {
            return Ok(t);
        }
        names.push(t.task.clone());
        if t.task.contains(name) {
            matches.push(t);
        }
    }
    match matches.len() {
        1 => Ok(matches.remove(0)),
        0 => anyhow::bail!(
            "no trajectory in {} matches {name:?}{}; `scene-llm tasks` lists them",
            path.display(),
            suggestions(name, &names)
        ),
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
