//! `scene-llm serve`: the live planning demo in the browser (`agent::live`).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result};

use agent::live::{NamedPlanner, Shared};
use agent::planning::SceneLlm;

/// `scene-llm serve`.
#[derive(clap::Args)]
pub struct ServeArgs {
    /// Where to listen: loopback by default; port 0 picks a free one.
    #[arg(default_value = "127.0.0.1:8080")]
    addr: String,
    /// Trajectories to offer (default: the bundled valid_seen).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Scene-LLM checkpoint to offer beside the bundled model and the oracle (repeatable),
    /// named by its folder.
    #[arg(long)]
    checkpoint: Vec<PathBuf>,
    /// Where each episode's log and viewer go, one folder per episode.
    #[arg(long, default_value = "runs/serve")]
    out: PathBuf,
    /// Episodes running at once, at most; more are refused until one ends.
    #[arg(long, default_value_t = 24)]
    max_episodes: usize,
}

impl ServeArgs {
    pub fn run(self, data_dir: Option<&Path>) -> Result<()> {
        let (statics, data) = super::statics_and_episodes(data_dir, self.data.clone())?;
        let bundled = agent::data::checkpoint_or_bundled(None)?;
        let mut planners = vec![NamedPlanner {
            name: "scene-llm".into(),
            model: Some(Arc::new(
                SceneLlm::load(&bundled, &statics.constants)
                    .with_context(|| format!("loading the bundled model {}", bundled.display()))?,
            )),
        }];
        planners.push(NamedPlanner {
            name: "oracle".into(),
            model: None,
        });
        for dir in &self.checkpoint {
            let stem = dir
                .file_name()
                .map_or_else(|| "checkpoint".into(), |n| n.to_string_lossy().into_owned());
            let mut name = stem.clone();
            let mut k = 2;
            while planners.iter().any(|p| p.name == name) {
                name = format!("{stem}-{k}");
                k += 1;
            }
            let model = SceneLlm::load(dir, &statics.constants)
                .with_context(|| format!("--checkpoint {}", dir.display()))?;
            planners.push(NamedPlanner {
                name,
                model: Some(Arc::new(model)),
            });
        }
        let loopback = self
            .addr
            .parse::<std::net::SocketAddr>()
            .map_or(self.addr.starts_with("localhost:"), |a| {
                a.ip().is_loopback()
            });
        if !loopback {
            eprintln!(
                "note: {} is not a loopback address: anyone who can reach it can run episodes here",
                self.addr
            );
        }
        let names: Vec<String> = planners.iter().map(|p| p.name.clone()).collect();
        let shared = Shared::new(statics, &data, planners, &self.out, self.max_episodes)?;
        let (tasks, out) = (shared.catalogue.len(), shared.out.clone());
        agent::live::serve(shared, &self.addr, |at| {
            println!(
                "serving the live demo at http://{at}/ ({tasks} tasks from {}; planners {}; \
                 episode logs in {}; Ctrl-C stops)",
                data.display(),
                names.join(", "),
                out.display()
            );
        })
    }
}
