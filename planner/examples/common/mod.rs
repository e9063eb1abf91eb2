//! What the goal-parser examples share: the distinct goals of a split and their token states.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use candle_core::Device;
use planner::goal_parse::{annotated_goals, GoalParse};
use planner::text_encoder::TextEncoder;

pub type Error = Box<dyn std::error::Error>;

/// What an example's command line `TRAIN.jsonl.gz OTHER [RUN]` gives: OTHER, and the train
/// split's distinct goals as their parameters and token states.
pub struct TrainGoals {
    pub other: PathBuf,
    pub targets: Vec<GoalParse>,
    pub blocks: Vec<Vec<f32>>,
}

/// Reads the command line (`usage` is the error when a path is missing) and the train goals.
pub fn train_goals(usage: &str) -> Result<TrainGoals, Error> {
    let mut args = std::env::args_os().skip(1).map(PathBuf::from);
    let (Some(train), Some(other)) = (args.next(), args.next()) else {
        return Err(usage.into());
    };
    let run = args.next();
    let (texts, targets) = distinct_goals(&train)?;
    let blocks = token_states(&texts, run.as_deref())?;
    Ok(TrainGoals {
        other,
        targets,
        blocks,
    })
}

/// Each distinct goal text of an ALFRED split with the parameters of the first trajectory that
/// has it, in the file's order (what `scene-llm train --goal-parse` fits on).
pub fn distinct_goals(split: &Path) -> Result<(Vec<String>, Vec<GoalParse>), Error> {
    let (mut texts, mut targets) = (Vec::new(), Vec::new());
    let mut seen = HashSet::new();
    for (text, target) in annotated_goals(split)? {
        if seen.insert(text.clone()) {
            texts.push(text);
            targets.push(target);
        }
    }
    Ok((texts, targets))
}

/// The token states of `texts`: from a training run's cache (`goals.json`, `goals.safetensors`)
/// where `run` is given and holds them, else from the bundled goal encoder.
pub fn token_states(texts: &[String], run: Option<&Path>) -> Result<Vec<Vec<f32>>, Error> {
    let mut cache: HashMap<String, Vec<f32>> = HashMap::new();
    if let Some(run) = run {
        let texts_path = run.join("goals.json");
        let cached: Vec<String> = serde_json::from_str(&std::fs::read_to_string(&texts_path)?)
            .map_err(|e| format!("{}: {e}", texts_path.display()))?;
        let states_path = run.join("goals.safetensors");
        for (name, t) in candle_core::safetensors::load(&states_path, &Device::Cpu)? {
            let text = name
                .strip_prefix('f')
                .and_then(|i| i.parse::<usize>().ok())
                .and_then(|i| cached.get(i))
                .ok_or_else(|| format!("{}: tensor {name} names no goal", states_path.display()))?;
            cache.insert(text.clone(), t.flatten_all()?.to_vec1::<f32>()?);
        }
    }
    let mut encoder = None;
    let mut out = Vec::with_capacity(texts.len());
    for (i, text) in texts.iter().enumerate() {
        if let Some(states) = cache.remove(text) {
            out.push(states);
            continue;
        }
        if encoder.is_none() {
            encoder = Some(TextEncoder::load(&envs::bundled::ENCODER.require()?)?);
        }
        out.push(
            encoder
                .as_ref()
                .ok_or("no goal encoder")?
                .token_states(text)?,
        );
        if (i + 1) % 2000 == 0 {
            eprintln!("{} of {} goals encoded", i + 1, texts.len());
        }
    }
    Ok(out)
}
