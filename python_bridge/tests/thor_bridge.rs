//! The full path: Rust → pyo3 → the unmodified ai2thor client → AI2-THOR's wire protocol →
//! the built-in simulator (`thor-standin`). Needs Python with ai2thor 5.x (see `.ci/run`):
//! `cargo test -p python_bridge --features thor`.
#![cfg(feature = "thor")]
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use envs::alfred::{expert_actions, read_records, Constants, Episode, Goal, Layouts};
use envs::{Env, EnvError, Simulator};
use python_bridge::thor::{ThorConfig, ThorEnv};

fn data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/alfred")
}

fn config(home: &Path, executable: &Path) -> ThorConfig {
    ThorConfig {
        home: Some(home.to_path_buf()),
        ..ThorConfig::standin(executable)
    }
}

/// Whether every pixel shows the same object (or the same kind of nothing) in both frames.
fn same_instances(a: &envs::Observation, b: &envs::Observation) -> bool {
    let label = |o: &envs::Observation, i: u32| {
        let inst = &o.instances[i as usize];
        (inst.object.clone(), inst.class.clone())
    };
    a.frame.instance.len() == b.frame.instance.len()
        && a.frame
            .instance
            .iter()
            .zip(&b.frame.instance)
            .all(|(&x, &y)| label(a, x) == label(b, y))
}

#[test]
fn expert_replay_through_ai2thor_matches_the_direct_replay() {
    let home = tempfile::tempdir().unwrap();
    let layouts = Arc::new(Layouts::load(&data().join("layouts.json.gz")).unwrap());
    let constants = Arc::new(Constants::load(&data().join("constants.json")).unwrap());
    let records = read_records(&data().join("valid_seen.jsonl.gz")).unwrap();
    let mut direct = Simulator::new(layouts, constants);
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_thor-standin"));
    let mut thor = ThorEnv::start(config(home.path(), &exe)).unwrap();
    assert!(thor.version().starts_with("5."), "{}", thor.version());

    let (mut compared, mut succeeded) = (0, 0);
    // Every 10th trajectory: 26 of 251, across task types and floor plans.
    for record in records.iter().step_by(10) {
        let trajectory = Arc::new(record.parse().unwrap());
        let episode = Episode {
            trajectory: Arc::clone(&trajectory),
            repeat_idx: 0,
        };
        let goal = Goal::from_trajectory(&trajectory).unwrap();
        let actions = expert_actions(&trajectory).unwrap();
        let task = &trajectory.task;
        assert_eq!(
            direct.reset(&episode).unwrap(),
            thor.reset(&episode).unwrap(),
            "{task}"
        );
        for (i, action) in actions.iter().enumerate() {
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
        assert_eq!(ds.heated, ts.heated, "{task}");
        assert_eq!(ds.cooled, ts.cooled, "{task}");
        assert_eq!(ds.cleaned, ts.cleaned, "{task}");
        assert_eq!(ds.inventory, ts.inventory, "{task}");
        let (dobs, tobs) = (direct.observe().unwrap(), thor.observe().unwrap());
        assert_eq!(dobs.frame.rgb, tobs.frame.rgb, "{task}: RGB");
        assert_eq!(dobs.frame.depth_m, tobs.frame.depth_m, "{task}: depth");
        assert!(same_instances(&dobs, &tobs), "{task}: instance masks");
        compared += 1;
        succeeded += usize::from(goal.progress(&ts).success());
    }
    assert_eq!(compared, 26);
    // The direct expert replay succeeds on 99.2% of valid_seen; these should nearly all pass.
    assert!(
        succeeded >= 24,
        "{succeeded} of {compared} expert replays succeeded"
    );
}

#[test]
fn a_dying_server_is_an_error_and_the_next_reset_restarts_it() {
    let home = tempfile::tempdir().unwrap();
    // A launcher that records the stand-in's pid, so the test can kill it mid-episode.
    let pid_file = home.path().join("pid");
    let launcher = home.path().join("launch.sh");
    std::fs::write(
        &launcher,
        format!(
            "#!/bin/sh\necho $$ > {}\nexec {} \"$@\"\n",
            pid_file.display(),
            env!("CARGO_BIN_EXE_thor-standin")
        ),
    )
    .unwrap();
    std::process::Command::new("chmod")
        .args(["+x", &launcher.display().to_string()])
        .status()
        .unwrap();
    let records = read_records(&data().join("valid_seen.jsonl.gz")).unwrap();
    let episode = Episode {
        trajectory: Arc::new(records[0].parse().unwrap()),
        repeat_idx: 0,
    };
    let mut thor = ThorEnv::start(ThorConfig {
        server_timeout_s: 20.0,
        ..config(home.path(), &launcher)
    })
    .unwrap();
    thor.reset(&episode).unwrap();
    assert!(thor.step(&envs::Action::RotateLeft).unwrap().succeeded());
    let pid = std::fs::read_to_string(&pid_file).unwrap();
    std::process::Command::new("kill")
        .args(["-9", pid.trim()])
        .status()
        .unwrap();
    // Dead once the kernel has made it a zombie (its parent, Python, reaps it).
    let stat = format!("/proc/{}/stat", pid.trim());
    let dead = || {
        std::fs::read_to_string(&stat)
            .map(|s| {
                s.rsplit(')')
                    .next()
                    .is_some_and(|rest| rest.trim_start().starts_with('Z'))
            })
            .unwrap_or(true)
    };
    let waited = std::time::Instant::now();
    while !dead() && waited.elapsed().as_secs() < 10 {
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let err = thor.step(&envs::Action::RotateLeft).unwrap_err();
    assert!(matches!(err, EnvError::Backend { .. }), "{err}");
    assert!(err.to_string().contains("AI2-THOR"), "{err}");
    assert!(err.to_string().contains("exited (status -9)"), "{err}");
    // A fresh controller and stand-in for the next episode.
    thor.reset(&episode).unwrap();
    assert!(thor.step(&envs::Action::RotateLeft).unwrap().succeeded());
    assert_ne!(std::fs::read_to_string(&pid_file).unwrap(), pid);
}

#[test]
fn a_missing_build_is_a_config_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("thor.json");
    std::fs::write(&path, r#"{"executable": "/nonexistent/thor-build"}"#).unwrap();
    let e = ThorConfig::load(&path).unwrap_err().to_string();
    assert!(
        e.contains("thor.json") && e.contains("/nonexistent/thor-build"),
        "{e}"
    );
    std::fs::write(&path, r#"{"screen": 3}"#).unwrap();
    let e = ThorConfig::load(&path).unwrap_err().to_string();
    assert!(e.contains("unknown field `screen`"), "{e}");
}
