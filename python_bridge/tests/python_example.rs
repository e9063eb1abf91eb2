//! README's Python example: a script that imports only ai2thor (and numpy) steps ALFRED
//! trajectories on the built-in simulator. Needs a virtual environment with ai2thor 5.x
//! (`VIRTUAL_ENV`, as `.ci/run` sets it).
#![cfg(feature = "thor")]
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use envs::alfred::read_records;
use serde_json::Value;

fn python() -> PathBuf {
    let venv = std::env::var_os("VIRTUAL_ENV")
        .expect("VIRTUAL_ENV must name a virtual environment with ai2thor (see .ci/run)");
    Path::new(&venv).join("bin/python")
}

/// What the expert holds at the end: its last pickup not followed by a put.
fn expected_held(index: usize) -> Vec<String> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/alfred");
    let records = read_records(&dir.join("valid_seen.jsonl.gz")).unwrap();
    let t = records[index].parse().unwrap();
    let mut held = Vec::new();
    for low in &t.plan.unwrap().low_actions {
        match low.api_action.action.as_str() {
            "PickupObject" => held = low.api_action.object_id.clone().into_iter().collect(),
            "PutObject" => held.clear(),
            _ => {}
        }
    }
    held
}

#[test]
fn the_plain_python_example_steps_alfred_trajectories() {
    let home = tempfile::tempdir().unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/step_alfred.py");
    // A look_at task (lamps switched off) and a clean task (everything made dirty) over the
    // default named pipes, and the first again over 5.x's WSGI (HTTP) server.
    for (index, transport) in [(0usize, "fifo"), (109, "fifo"), (0, "wsgi")] {
        let out = Command::new(python())
            .arg(&script)
            .arg(env!("CARGO_BIN_EXE_thor-standin"))
            .arg(index.to_string())
            .arg(transport)
            .env("HOME", home.path())
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            out.status.success(),
            "trajectory {index} ({transport}): {stderr}"
        );
        let report: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(report["failed_steps"], 0, "{report}");
        let held: Vec<String> = serde_json::from_value(report["held"].clone()).unwrap();
        assert_eq!(held, expected_held(index), "{report}");
        // Depth in metres: within the room, nothing closer than the camera's near plane.
        let d: Vec<f64> = serde_json::from_value(report["depth_m"].clone()).unwrap();
        assert!(d[0] > 0.02 && d[1] < 15.0, "{report}");
        assert!(
            report["instances_in_view"].as_u64().unwrap() >= 1,
            "{report}"
        );
    }
}
