//! `scene-llm eval --env thor`: the agent → pyo3 → the unmodified ai2thor client → wire →
//! the built-in simulator, against the same evaluation on the built-in simulator directly.
//! Needs the `thor` feature, Python with ai2thor 5.x, and `thor-standin` built in the same
//! target folder (`.ci/run` does all three).
#![cfg(feature = "thor")]
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn standin() -> PathBuf {
    // target/<profile>/deps/thor_eval-… → target/<profile>/thor-standin
    let exe = std::env::current_exe().unwrap();
    let path = exe.parent().unwrap().parent().unwrap().join("thor-standin");
    assert!(
        path.is_file(),
        "{} is missing: build it with the tests (cargo test -p python_bridge -p agent --features agent/thor,python_bridge/thor)",
        path.display()
    );
    path
}

fn eval(dir: &Path, name: &str, extra: &[&str]) -> (Value, String) {
    let results = dir.join(format!("{name}.jsonl"));
    let json = dir.join(format!("{name}.json"));
    let out = Command::new(env!("CARGO_BIN_EXE_scene-llm"))
        .args([
            "eval",
            "--planner",
            "oracle",
            "--episodes",
            "6",
            "--workers",
            "2",
        ])
        .arg("--results")
        .arg(&results)
        .arg("--json")
        .arg(&json)
        .args(extra)
        .env("HOME", dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{name}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    (summary, std::fs::read_to_string(results).unwrap())
}

#[test]
fn an_evaluation_through_ai2thor_scores_as_the_built_in_one() {
    let dir = tempfile::tempdir().unwrap();
    let (direct, _) = eval(dir.path(), "builtin", &[]);
    let exe = standin();
    let (thor, lines) = eval(
        dir.path(),
        "thor",
        &["--env", "thor", "--thor-executable", exe.to_str().unwrap()],
    );
    assert_eq!(direct, thor);
    assert!(direct["episodes"].as_u64() == Some(6), "{direct}");
    let header: Value = serde_json::from_str(lines.lines().next().unwrap()).unwrap();
    assert_eq!(header["env"], "thor");
}

#[test]
fn a_thor_evaluation_without_a_usable_build_fails_naming_it() {
    let out = Command::new(env!("CARGO_BIN_EXE_scene-llm"))
        .args([
            "eval",
            "--planner",
            "oracle",
            "--episodes",
            "1",
            "--env",
            "thor",
        ])
        .args(["--thor-executable", "/nonexistent/thor"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("/nonexistent/thor"), "{stderr}");
}

#[test]
fn an_episode_whose_simulator_dies_is_recorded_as_failed_and_the_run_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    // A build killed 1.5 s after it starts, mid-episode (an oracle episode takes ≈ 0.4 s); the
    // next episode starts a fresh one, so the run must record the dead ones and finish the rest.
    let launcher = dir.path().join("dying-thor.sh");
    std::fs::write(
        &launcher,
        format!(
            "#!/bin/sh\n{} \"$@\" &\npid=$!\n(sleep 1.5; kill -9 $pid) &\nwait $pid\n",
            standin().display()
        ),
    )
    .unwrap();
    Command::new("chmod")
        .arg("+x")
        .arg(&launcher)
        .status()
        .unwrap();
    let config = dir.path().join("thor.json");
    std::fs::write(&config, r#"{"server_timeout_s": 5.0}"#).unwrap();
    let results = dir.path().join("dying.jsonl");
    let out = Command::new(env!("CARGO_BIN_EXE_scene-llm"))
        .args([
            "eval",
            "--planner",
            "oracle",
            "--episodes",
            "12",
            "--workers",
            "1",
        ])
        .args(["--env", "thor"])
        .arg("--thor-config")
        .arg(&config)
        .arg("--thor-executable")
        .arg(&launcher)
        .arg("--results")
        .arg(&results)
        .env("HOME", dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&results).unwrap();
    let episodes: Vec<Value> = text
        .lines()
        .skip(1)
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(episodes.len(), 12);
    let died: Vec<&Value> = episodes
        .iter()
        .filter(|e| {
            e["ended_because"]
                .as_str()
                .unwrap()
                .starts_with("error: AI2-THOR")
        })
        .collect();
    assert!(
        !died.is_empty(),
        "no episode outlived its 1.5 s build: {text}"
    );
    assert!(died.len() < episodes.len(), "no episode ran: {text}");
    assert!(died.iter().all(|e| e["success"] == false), "{text}");
}
