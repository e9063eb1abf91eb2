//! `scene-llm tasks [PATTERN]`: the tasks of an episodes file, for `demo --task` and
//! `render --task`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// `scene-llm tasks`.
#[derive(clap::Args)]
pub struct TasksArgs {
    /// Show only task names that contain this.
    pattern: Option<String>,
    /// Episodes (default: the bundled valid_seen).
    #[arg(long)]
    data: Option<PathBuf>,
}

impl TasksArgs {
    pub fn run(self, data_dir: Option<&Path>) -> Result<()> {
        let data = match self.data {
            Some(d) => d,
            None => super::data_dir(data_dir)?.join(agent::data::VALID_SEEN),
        };
        tasks(&data, self.pattern.as_deref())
    }
}

pub fn tasks(data: &Path, pattern: Option<&str>) -> Result<()> {
    let records =
        envs::alfred::read_records(data).with_context(|| format!("reading {}", data.display()))?;
    let mut shown = 0;
    for record in &records {
        let t = record.parse()?;
        if pattern.is_none_or(|p| t.task.contains(p)) {
            println!(
                "{}  ({} annotations) {}",
                t.task,
                t.turk_annotations.anns.len(),
                t.turk_annotations
                    .anns
                    .first()
                    .map_or("", |a| a.task_desc.as_str())
            );
            shown += 1;
        }
    }
    match pattern {
        Some(p) if shown == 0 => {
            let names: Vec<String> = records
                .iter()
                .map(|r| r.parse().map(|t| t.task))
                .collect::<envs::Result<_>>()?;
            anyhow::bail!(
                "no task in {} contains {p:?}{}",
                data.display(),
                agent::data::suggestions(p, &names)
            )
        }
        _ => eprintln!("{shown} of {} tasks", records.len()),
    }
    Ok(())
}
