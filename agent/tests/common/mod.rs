//! What the loop tests share: the bundled data and model, and one bundled episode.

use std::path::PathBuf;
use std::sync::Arc;

use agent::data::{default_checkpoint, default_dir, default_trajectories, StaticData};
use agent::planning::SceneLlm;
use envs::alfred::{episodes, read_records, Episode};

/// The bundled data, the bundled model, and the first annotation of the bundled trajectory
/// whose task name contains `task`.
#[allow(clippy::unwrap_used, dead_code)] // dead in the test files that only open a browser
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

/// Debian's Chromium, if installed. CI installs it and sets SCENE_LLM_REQUIRE_CHROMIUM, so that
/// there its absence fails the test.
#[allow(dead_code)] // not every test file opens a browser
pub fn chromium() -> Option<PathBuf> {
    let found = ["chromium", "chromium-browser"].iter().find_map(|name| {
        std::env::var_os("PATH").and_then(|paths| {
            std::env::split_paths(&paths)
                .map(|d| d.join(name))
                .find(|p| p.is_file())
        })
    });
    if found.is_none() {
        assert!(
            std::env::var_os("SCENE_LLM_REQUIRE_CHROMIUM").is_none(),
            "SCENE_LLM_REQUIRE_CHROMIUM is set but no chromium is on PATH (apt-get install chromium)"
        );
        eprintln!("no chromium on PATH: the browser test is skipped (apt-get install chromium)");
    }
    found
}
