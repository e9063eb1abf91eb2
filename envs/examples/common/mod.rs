//! What the benchmark examples share: the bundled layouts, constants and valid_seen.

use std::sync::Arc;

use envs::alfred::{read_records, Constants, Layouts, Trajectory};

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/alfred");

/// The bundled layouts and constants.
pub fn statics() -> Result<(Arc<Layouts>, Arc<Constants>), Box<dyn std::error::Error>> {
    Ok((
        Arc::new(Layouts::load(format!("{DIR}/layouts.json.gz").as_ref())?),
        Arc::new(Constants::load(format!("{DIR}/constants.json").as_ref())?),
    ))
}

/// The first `n` bundled valid_seen trajectories.
pub fn valid_seen(n: usize) -> Result<Vec<Trajectory>, Box<dyn std::error::Error>> {
    Ok(read_records(format!("{DIR}/valid_seen.jsonl.gz").as_ref())?
        .iter()
        .take(n)
        .map(|r| r.parse())
        .collect::<Result<_, _>>()?)
}
