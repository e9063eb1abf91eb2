//! `scene-llm view`: a static viewer of episode logs and of a run's results, opened from
//! `file://` as it is (plain JavaScript, no build step, no network). The data is loaded by
//! `<script src>`, not `fetch`, because browsers refuse `fetch` of `file://` URLs.
//!
//! Layout of a viewer folder: `index.html`, `viewer.js`, `viewer.css`, `index.js` (the run's
//! episodes), `episodes/ID.js` (one logged episode: header, plan, steps, map) and
//! `frames/ID/{rgb,depth,seg}_NNNN.png` (+ `mask_NNNN.png` at interaction steps), re-rendered
//! from the log by the built-in simulator so that logs stay small; with `--gif`, also
//! `gifs/ID.gif`. `--serve` serves the folder on loopback.

mod episode;
mod serve;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;

use crate::episode::EpisodeResult;
pub use episode::{write_episode, EpisodeView};
pub use serve::serve;
pub(crate) use serve::{resolve, serve_file, Resolved};

const INDEX_HTML: &str = include_str!("index.html");
const VIEWER_JS: &str = include_str!("viewer.js");
const VIEWER_CSS: &str = include_str!("viewer.css");

/// An episode's name in the viewer: its log's name without `.jsonl`, `%` written `~` (a `%` in
/// a file name would be read as an escape in the URL that loads it).
pub fn episode_id(task: &str, repeat_idx: usize) -> String {
    crate::episode_log::log_name(task, repeat_idx)
        .trim_end_matches(".jsonl")
        .replace('%', "~")
}

/// One row of the run index.
#[derive(Clone, Debug, Serialize)]
pub struct IndexRow {
    pub id: String,
    pub task: String,
    pub repeat_idx: usize,
    pub task_type: String,
    pub goal: String,
    pub success: bool,
    pub goal_conditions_met: usize,
    pub goal_conditions_total: usize,
    pub path_len_agent: usize,
    pub path_len_expert: usize,
    pub ended_because: String,
    /// Whether the viewer holds this episode's steps (it had a log).
    pub logged: bool,
}

impl IndexRow {
    pub fn of(r: &EpisodeResult, logged: bool) -> IndexRow {
        IndexRow {
            id: episode_id(&r.task, r.repeat_idx),
            task: r.task.clone(),
            repeat_idx: r.repeat_idx,
            task_type: r.task_type.clone(),
            goal: r.goal_instruction.clone(),
            success: r.success,
            goal_conditions_met: r.goal_conditions_met,
            goal_conditions_total: r.goal_conditions_total,
            path_len_agent: r.path_len_agent,
            path_len_expert: r.path_len_expert,
            ended_because: r.ended_because.to_string(),
            logged,
        }
    }
}

/// `window.SCENE_LLM_DATA[key] = value;` — how the data files hand their JSON to the page.
pub fn data_script(key: &str, value: &impl Serialize) -> Result<String> {
    // `</` inside a string would end an inline script; escaped, it is the same JSON.
    let json = serde_json::to_string(value)?.replace("</", "<\\/");
    Ok(format!(
        "(window.SCENE_LLM_DATA = window.SCENE_LLM_DATA || {{}})[{}] = {json};\n",
        serde_json::to_string(key)?
    ))
}

/// Writes the page, its script and style, and `index.js` over `rows` into `out`.
pub fn write_shell(out: &Path, title: &str, rows: &[IndexRow]) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let html = INDEX_HTML.replace("{{title}}", &html_escape(title));
    for (name, text) in [
        ("index.html", html.as_str()),
        ("viewer.js", VIEWER_JS),
        ("viewer.css", VIEWER_CSS),
    ] {
        crate::files::write_atomic(&out.join(name), text.as_bytes())?;
    }
    #[derive(Serialize)]
    struct Index<'a> {
        title: &'a str,
        episodes: &'a [IndexRow],
    }
    let index = data_script(
        "index",
        &Index {
            title,
            episodes: rows,
        },
    )?;
    crate::files::write_atomic(&out.join("index.js"), index.as_bytes())
}

/// One episode's log, `dir/log.jsonl`, made into a viewer of its own in `dir` (a demo's, a
/// live episode's).
pub fn write_single(
    dir: &Path,
    layouts: std::sync::Arc<envs::alfred::Layouts>,
    constants: std::sync::Arc<envs::alfred::Constants>,
    title: &str,
) -> Result<EpisodeView> {
    let table_path = envs::bundled::SEMANTIC.require()?;
    let table = planner::SemanticTable::load(&table_path)
        .with_context(|| format!("loading {}", table_path.display()))?;
    let view = write_episode(
        &dir.join("log.jsonl"),
        dir,
        layouts,
        constants,
        &table,
        false,
    )?;
    write_shell(dir, title, &[IndexRow::of(&view.result, true)])?;
    Ok(view)
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The episode logs a `--logs` argument names: the `.jsonl` files of a folder (its
/// `run.json` left out), or one log file.
pub fn logs_in(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    let mut logs: Vec<PathBuf> = std::fs::read_dir(path)
        .with_context(|| format!("reading --logs {}", path.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "jsonl"))
        .collect();
    logs.sort();
    Ok(logs)
}
