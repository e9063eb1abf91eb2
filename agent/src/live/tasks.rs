//! The tasks the server offers: every trajectory of its episodes file, found by name or by words
//! of its annotated goals. A client names a task only by its name in this list.

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result};
use envs::alfred::Trajectory;
use serde::Serialize;

pub struct Catalogue {
    trajectories: Vec<Arc<Trajectory>>,
    /// Each task's row, and its name and goals in lower case (what a search reads).
    rows: Vec<(TaskRow, String)>,
}

/// A search reads at most this many characters and words of its query.
const MAX_QUERY_CHARS: usize = 200;
const MAX_QUERY_WORDS: usize = 12;

/// One task as the page lists it.
#[derive(Clone, Debug, Serialize)]
pub struct TaskRow {
    pub task: String,
    pub task_type: String,
    pub scene: String,
    /// The annotations' goal instructions, by repeat index.
    pub goals: Vec<String>,
}

impl Catalogue {
    pub fn load(path: &Path) -> Result<Catalogue> {
        let records = envs::alfred::read_records(path)
            .with_context(|| format!("reading {}", path.display()))?;
        let trajectories = records
            .iter()
            .map(|r| r.parse().map(Arc::new))
            .collect::<envs::Result<Vec<_>>>()
            .with_context(|| format!("reading {}", path.display()))?;
        anyhow::ensure!(
            !trajectories.is_empty(),
            "{} holds no trajectories",
            path.display()
        );
        let rows = trajectories
            .iter()
            .map(|t| {
                let r = row(t);
                let text = format!("{} {}", r.task, r.goals.join(" ")).to_lowercase();
                (r, text)
            })
            .collect();
        Ok(Catalogue { trajectories, rows })
    }

    pub fn len(&self) -> usize {
        self.trajectories.len()
    }

    pub fn is_empty(&self) -> bool {
        self.trajectories.is_empty()
    }

    pub fn get(&self, task: &str) -> Option<&Arc<Trajectory>> {
        self.trajectories.iter().find(|t| t.task == task)
    }

    /// An unknown task's message, with the nearest names.
    pub fn unknown(&self, task: &str) -> String {
        let shown: String = task.chars().take(120).collect();
        // Edit distances to every name cost the square of the length: no suggestion for a
        // name longer than any task's.
        let longest = self
            .trajectories
            .iter()
            .map(|t| t.task.len())
            .max()
            .unwrap_or(0);
        if task.len() > longest + 20 {
            return format!("no task named {shown:?} here (longer than any task's name)");
        }
        let names: Vec<String> = self.trajectories.iter().map(|t| t.task.clone()).collect();
        format!(
            "no task named {shown:?} here{}",
            crate::data::suggestions(task, &names)
        )
    }

    /// The tasks whose name or goals hold every word of `query` (any case), first `limit`,
    /// and how many matched.
    pub fn search(&self, query: &str, limit: usize) -> (usize, Vec<TaskRow>) {
        let query: String = query.chars().take(MAX_QUERY_CHARS).collect();
        let mut words: Vec<String> = query
            .split_whitespace()
            .take(MAX_QUERY_WORDS)
            .map(str::to_lowercase)
            .collect();
        words.sort();
        words.dedup();
        let mut matched = 0;
        let mut rows = Vec::new();
        for (row, text) in &self.rows {
            if words.iter().all(|w| text.contains(w.as_str())) {
                matched += 1;
                if rows.len() < limit {
                    rows.push(row.clone());
                }
            }
        }
        (matched, rows)
    }
}

pub fn row(t: &Trajectory) -> TaskRow {
    // As `Episode::goal_instruction` reads them.
    let goals = t
        .turk_annotations
        .anns
        .iter()
        .map(|a| a.task_desc.clone())
        .collect();
    TaskRow {
        task: t.task.clone(),
        task_type: t.task_type.clone().unwrap_or_default(),
        scene: t.scene.floor_plan.clone(),
        goals,
    }
}
