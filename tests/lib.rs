//! Shared helpers for the cross-crate tests: the bundled data, loaded once per test.

use std::sync::Arc;

use agent::data::{self, StaticData};
use envs::alfred::{read_records, Trajectory};
use envs::Simulator;

/// The bundled valid_seen trajectories.
pub fn valid_seen() -> Vec<Trajectory> {
    read_records(&data::default_trajectories())
        .expect("bundled valid_seen")
        .iter()
        .map(|r| r.parse().expect("bundled trajectory parses"))
        .collect()
}

/// A simulator over the bundled layouts and constants, with the default (ray-cast) visibility.
pub fn simulator() -> Simulator {
    simulator_with(envs::sim::Visibility::default())
}

/// The same under another visibility rule.
pub fn simulator_with(visibility: envs::sim::Visibility) -> Simulator {
    let statics = StaticData::load(&data::default_dir()).expect("bundled layouts and constants");
    Simulator::new(Arc::clone(&statics.layouts), Arc::clone(&statics.constants))
        .with_visibility(visibility)
}
