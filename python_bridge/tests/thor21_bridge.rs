//! The full path with ai2thor 2.1.0, the version ALFRED pins: Rust → pyo3 → the unmodified
//! 2.1.0 client (an HTTP server; Unity POSTs to it) → thor-standin's HTTP side. Its own test
//! binary, because one process imports one ai2thor. Needs `SCENE_LLM_THOR21_SITE`, the
//! site-packages of an environment with ai2thor 2.1.0 (see `.ci/run`).
#![cfg(feature = "thor")]
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use envs::alfred::{expert_actions, read_records, Constants, Episode, Goal, Layouts};
use envs::{Env, Simulator};
use python_bridge::thor::{ThorConfig, ThorEnv};

#[test]
fn expert_replay_through_ai2thor_2_1_0_matches_the_direct_replay() {
    let site = std::env::var_os("SCENE_LLM_THOR21_SITE")
        .expect("SCENE_LLM_THOR21_SITE must name the site-packages of ai2thor 2.1.0 (see .ci/run)");
    let home = tempfile::tempdir().unwrap();
    // 2.1.0 demands a working xdpyinfo when one is on PATH; the stand-in needs no X server.
    // (Set before Python starts: the interpreter copies the environment once.)
    let bin = home.path().join("bin");
    std::fs::create_dir(&bin).unwrap();
    std::os::unix::fs::symlink("/usr/bin/which", bin.join("which")).unwrap();
    std::env::set_var("PATH", &bin);

    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/alfred");
    let layouts = Arc::new(Layouts::load(&data.join("layouts.json.gz")).unwrap());
    let constants = Arc::new(Constants::load(&data.join("constants.json")).unwrap());
    let records = read_records(&data.join("valid_seen.jsonl.gz")).unwrap();
    let mut direct = Simulator::new(layouts, constants);
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_thor-standin"));
    let mut thor = ThorEnv::start(ThorConfig {
        home: Some(home.path().to_path_buf()),
        python_path: vec![PathBuf::from(site)],
        ..ThorConfig::standin(&exe)
    })
    .unwrap();
    assert_eq!(thor.version(), "2.1.0");

    let mut compared = 0;
    for record in records.iter().skip(5).step_by(25) {
        let trajectory = Arc::new(record.parse().unwrap());
        let episode = Episode {
            trajectory: Arc::clone(&trajectory),
            repeat_idx: 0,
        };
        let task = &trajectory.task;
        let goal = Goal::from_trajectory(&trajectory).unwrap();
        assert_eq!(
            direct.reset(&episode).unwrap(),
            thor.reset(&episode).unwrap(),
            "{task}"
        );
        for (i, action) in expert_actions(&trajectory).unwrap().iter().enumerate() {
            let d = direct.step(action).unwrap();
            let t = thor.step(action).unwrap();
            assert_eq!(
                d.succeeded(),
                t.succeeded(),
                "{task} step {i} {action}: {d:?} vs {t:?}"
            );
            assert_eq!(d.pose, t.pose, "{task} step {i} {action}");
            if !d.succeeded() {
                break;
            }
        }
        let (ds, ts) = (direct.world_state().unwrap(), thor.world_state().unwrap());
        assert_eq!(goal.progress(&ds), goal.progress(&ts), "{task}");
        let (dobs, tobs) = (direct.observe().unwrap(), thor.observe().unwrap());
        assert_eq!(dobs.frame.rgb, tobs.frame.rgb, "{task}: RGB");
        // 2.1.0's depth: 3 bytes (≈ 0.6 µm steps), clipped at 5 m.
        for (&a, &b) in dobs.frame.depth_m.iter().zip(&tobs.frame.depth_m) {
            assert!((a.min(5.0) - b).abs() < 1e-3, "{task}: depth {a} vs {b}");
        }
        let label = |o: &envs::Observation, i: u32| o.instances[i as usize].object.clone();
        assert!(
            dobs.frame
                .instance
                .iter()
                .zip(&tobs.frame.instance)
                .all(|(&x, &y)| label(&dobs, x) == label(&tobs, y)),
            "{task}: instance masks"
        );
        compared += 1;
    }
    assert_eq!(compared, 10);
}
