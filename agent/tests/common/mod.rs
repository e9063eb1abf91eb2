//! What the loop tests share: the bundled data and model, and one bundled episode.

use std::sync::Arc;

use agent::data::{default_checkpoint, default_dir, default_trajectories, StaticData};
use agent::planning::SceneLlm;
use envs::alfred::{episodes, read_records, Episode};

/// The bundled data, the bundled model, and the first annotation of the bundled trajectory
/// whose task name contains `task`.
#[allow(clippy::unwrap_used)]
pub fn bundled_episode(task: &str) -> (StaticData, SceneLlm, Episode) {
    let statics = StaticData::load(&default_dir()).unwrap();
    let records = read_records(&default_trajectories()).unwrap();
    let t = records
        .iter()
        .map(|r| r.parse().unwrap())
        .find(|t| t.task.contains(task))
        .unwrap();
    let episode = episodes(&[Arc::new(t)], None).remove(0);
    assert_eq!(episode.repeat_idx, 0);
    let planner = SceneLlm::load(&default_checkpoint(), &statics.constants).unwrap();
    (statics, planner, episode)
}
