//! `scene-llm view`: the static viewer of episode logs and of a run's results (`agent::viewer`).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use rayon::prelude::*;

use agent::data::StaticData;
use agent::viewer::{self, IndexRow};

/// `scene-llm view`.
#[derive(clap::Args)]
pub struct ViewArgs {
    /// An `eval --logs` folder, or one episode log.
    #[arg(long)]
    logs: Option<PathBuf>,
    /// A results file: the run's index; its episodes with a log link to their steps.
    #[arg(long)]
    results: Option<PathBuf>,
    /// The viewer's folder (created; existing viewer files in it are replaced).
    #[arg(long)]
    out: PathBuf,
    /// Also write each logged episode as an animated GIF (gifs/ID.gif).
    #[arg(long)]
    gif: bool,
    /// Then serve the viewer over HTTP (default 127.0.0.1:8000; port 0 picks a free one);
    /// without --logs or --results, serve a viewer written before.
    #[arg(long, num_args = 0..=1, default_missing_value = "127.0.0.1:8000", value_name = "ADDR")]
    serve: Option<String>,
}

impl ViewArgs {
    pub fn run(self, data_dir: Option<&Path>) -> Result<()> {
        let statics = StaticData::load(&super::data_dir(data_dir)?)?;
        view(
            &statics,
            &View {
                logs: self.logs.as_deref(),
                results: self.results.as_deref(),
                out: &self.out,
                gif: self.gif,
                serve: self.serve.as_deref(),
            },
        )
    }
}

/// [`ViewArgs`] borrowed.
struct View<'a> {
    logs: Option<&'a Path>,
    results: Option<&'a Path>,
    out: &'a Path,
    gif: bool,
    serve: Option<&'a str>,
}

fn view(statics: &StaticData, args: &View<'_>) -> Result<()> {
    if args.logs.is_none() && args.results.is_none() {
        // Only serve a viewer written before.
        let Some(addr) = args.serve else {
            anyhow::bail!("nothing to view: give --logs DIR (or one log) and/or --results FILE");
        };
        return serve(args.out, addr);
    }
    agent::files::check_output_dir(args.out, "--out")?;
    let start = Instant::now();
    let logs = match args.logs {
        Some(l) => viewer::logs_in(l)?,
        None => Vec::new(),
    };
    if let Some(l) = args.logs {
        anyhow::ensure!(
            !logs.is_empty(),
            "--logs {}: no episode logs (*.jsonl) there; `eval --logs DIR` writes them",
            l.display()
        );
    }
    let table_path = envs::bundled::SEMANTIC.require()?;
    let table = planner::SemanticTable::load(&table_path)
        .with_context(|| format!("loading {}", table_path.display()))?;
    let bar = indicatif::ProgressBar::new(logs.len() as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} episodes re-rendered (eta {eta})",
        )?
        .progress_chars("=> "),
    );
    let views = logs
        .par_iter()
        .map(|log| {
            let v = viewer::write_episode(
                log,
                args.out,
                statics.layouts.clone(),
                statics.constants.clone(),
                &table,
                args.gif,
            )
            .with_context(|| format!("viewing {}", log.display()));
            bar.inc(1);
            v
        })
        .collect::<Result<Vec<_>>>()?;
    bar.finish_and_clear();
    let logged: BTreeSet<&str> = views.iter().map(|v| v.id.as_str()).collect();
    let (title, rows) = match args.results {
        Some(path) => {
            let results = agent::eval::read_results(path)?;
            let rows: Vec<IndexRow> = results
                .episodes
                .iter()
                .map(|r| {
                    let id = viewer::episode_id(&r.task, r.repeat_idx);
                    IndexRow::of(r, logged.contains(id.as_str()))
                })
                .collect();
            (format!("run {}", path.display()), rows)
        }
        None => (
            format!(
                "episodes of {}",
                args.logs.map_or(String::new(), |l| l.display().to_string())
            ),
            views
                .iter()
                .map(|v| IndexRow::of(&v.result, true))
                .collect(),
        ),
    };
    viewer::write_shell(args.out, &title, &rows)?;
    let bytes = dir_bytes(args.out)?;
    println!(
        "wrote a viewer of {} episodes ({} with their steps) to {} in {:.1} s, {:.1} MB; open {}",
        rows.len(),
        views.len(),
        args.out.display(),
        start.elapsed().as_secs_f64(),
        bytes as f64 / 1e6,
        args.out.join("index.html").display()
    );
    for v in views.iter().filter(|v| !v.mismatches.is_empty()) {
        eprintln!(
            "warning: {} re-executed differently from its log: {}",
            v.id,
            v.mismatches.join("; ")
        );
    }
    match args.serve {
        Some(addr) => serve(args.out, addr),
        None => Ok(()),
    }
}

/// Serve `dir` until interrupted, printing its URL first.
pub fn serve(dir: &Path, addr: &str) -> Result<()> {
    viewer::serve(dir, addr, |at| {
        println!("serving {} at http://{at}/ (Ctrl-C stops)", dir.display());
    })
}

fn dir_bytes(dir: &Path) -> Result<u64> {
    let mut total = 0;
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let entry = entry?;
        let meta = entry.metadata()?;
        total += if meta.is_dir() {
            dir_bytes(&entry.path())?
        } else {
            meta.len()
        };
    }
    Ok(total)
}
