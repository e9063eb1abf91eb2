//! `scene-llm eval`, `merge` and `replay --log` as a user runs them, with the oracle planner
//! (fast, and independent of any checkpoint).

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn scene_llm() -> Command {
    Command::new(env!("CARGO_BIN_EXE_scene-llm"))
}

const EPISODES: &str = "14";

#[allow(clippy::unwrap_used)]
fn eval(results: &Path, json: &Path, extra: &[&str]) -> std::process::Output {
    scene_llm()
        .args([
            "eval",
            "--planner",
            "oracle",
            "--episodes",
            EPISODES,
            "--workers",
            "1",
        ])
        .arg("--results")
        .arg(results)
        .arg("--json")
        .arg(json)
        .args(extra)
        .output()
        .unwrap()
}

/// The bundled valid_seen as JSON lines.
fn bundled_text() -> String {
    use std::io::Read;
    let mut text = String::new();
    flate2::read::GzDecoder::new(std::fs::File::open(agent::data::default_trajectories()).unwrap())
        .read_to_string(&mut text)
        .unwrap();
    text
}

fn lines(path: &Path) -> usize {
    std::fs::read_to_string(path).map_or(0, |s| s.lines().count())
}

#[test]
fn a_killed_evaluation_resumes_to_the_same_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let (whole, whole_json) = (
        dir.path().join("whole.jsonl"),
        dir.path().join("whole.json"),
    );
    let run = eval(&whole, &whole_json, &[]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert_eq!(lines(&whole), 1 + 14, "a header and one line per episode");

    // Kill a second run with SIGKILL once a few episodes are on disk, then resume it.
    let (cut, cut_json) = (dir.path().join("cut.jsonl"), dir.path().join("cut.json"));
    let mut child = scene_llm()
        .args([
            "eval",
            "--planner",
            "oracle",
            "--episodes",
            EPISODES,
            "--workers",
            "1",
        ])
        .arg("--results")
        .arg(&cut)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while lines(&cut) < 1 + 4 && start.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL on Unix
    child.wait().unwrap();
    let at_kill = lines(&cut);
    assert!(
        (1 + 4..1 + 14).contains(&at_kill),
        "killed with {at_kill} lines; the test wants it mid-run"
    );
    let run = eval(&cut, &cut_json, &["--resume"]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(String::from_utf8_lossy(&run.stdout).contains("resumed:"));
    assert_eq!(lines(&cut), 1 + 14);
    let read = |p: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    let (a, b) = (read(&whole_json), read(&cut_json));
    assert_eq!(a, b, "resumed metrics differ from the uninterrupted run");
    for key in [
        "episodes",
        "success_rate",
        "goal_condition_rate",
        "plw_success_rate",
        "plw_goal_condition_rate",
        "hlp_accuracy",
        "hlp_prefix_accuracy",
        "parameters_accuracy",
        "by_task_type",
    ] {
        assert!(a.get(key).is_some(), "missing {key}");
    }
    assert_eq!(a["episodes"], 14);
    // The oracle completes ground-truth steps in order: every episode's completed steps are a
    // prefix of the truth, and an episode that succeeded pursued its task's parameters.
    assert_eq!(a["hlp_prefix_accuracy"], 1.0);
    let (sr, params) = (
        a["success_rate"].as_f64().unwrap(),
        a["parameters_accuracy"].as_f64().unwrap(),
    );
    assert!(params >= sr && sr > 0.5, "SR {sr}, parameters {params}");
    assert!(a["hlp_accuracy"].as_f64().unwrap() <= a["hlp_prefix_accuracy"].as_f64().unwrap());

    // Shards merge into the same metrics.
    let mut shards = Vec::new();
    for i in 0..2 {
        let p = dir.path().join(format!("shard{i}.jsonl"));
        let shard = format!("{i}/2");
        let run = eval(&p, &dir.path().join("s.json"), &["--shard", &shard]);
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
        shards.push(p);
    }
    let merged_json = dir.path().join("merged.json");
    let run = scene_llm()
        .arg("merge")
        .args(&shards)
        .arg("--out")
        .arg(dir.path().join("merged.jsonl"))
        .arg("--json")
        .arg(&merged_json)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert_eq!(read(&merged_json), a);

    // A missing shard, a shard short of an episode, and a shard given twice are each named,
    // and the merge is refused unless --force (whose summary lists them).
    let merge = |inputs: &[&Path], extra: &[&str]| {
        scene_llm()
            .arg("merge")
            .args(inputs)
            .arg("--out")
            .arg(dir.path().join("m.jsonl"))
            .arg("--json")
            .arg(dir.path().join("m.json"))
            .args(extra)
            .output()
            .unwrap()
    };
    let run = merge(&[&shards[0]], &[]);
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    // 14 episodes in two shards: shard 1/2 holds the 7 at odd places.
    assert!(
        err.contains("shard 1/2: no file (its 7 episodes are missing)"),
        "{err}"
    );
    assert!(
        !dir.path().join("m.jsonl").exists(),
        "a refused merge writes nothing"
    );
    let short = dir.path().join("short.jsonl");
    let text = std::fs::read_to_string(&shards[1]).unwrap();
    let kept: Vec<&str> = text.lines().collect();
    std::fs::write(&short, kept[..kept.len() - 1].join("\n") + "\n").unwrap();
    let dropped: serde_json::Value = serde_json::from_str(kept[kept.len() - 1]).unwrap();
    let dropped = format!(
        "{}#{}",
        dropped["task"].as_str().unwrap(),
        dropped["repeat_idx"]
    );
    let run = merge(&[&shards[0], &short], &[]);
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        err.contains("shard 1/2 (")
            && err.contains("holds 6 of its 7 episodes; missing: ")
            && err.contains(&dropped),
        "{err}"
    );
    let run = merge(&[&shards[0], &shards[1], &shards[1]], &[]);
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("overlap in 7 episodes"), "{err}");
    // A shard of another run (other loop options) is refused, whatever --force says.
    let other = dir.path().join("other.jsonl");
    let run = eval(
        &other,
        &dir.path().join("x.json"),
        &["--shard", "1/2", "--no-scene-update"],
    );
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let run = merge(&[&shards[0], &other], &["--force"]);
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        err.contains("other.jsonl comes from another run")
            && err
                .contains("the scene update (--no-scene-update turns it off): off here, on there"),
        "{err}"
    );
    let run = merge(&[&shards[0], &short], &["--force"]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let forced = read(&dir.path().join("m.json"));
    assert_eq!(forced["episodes"], 13);
    let problems = forced["merge_problems"].as_array().unwrap();
    assert_eq!(problems.len(), 1, "{problems:?}");
    assert!(problems[0].as_str().unwrap().contains(&dropped));

    // A results file of the previous format (no --episodes in its header) resumes, and its
    // header becomes the current one; another --episodes extends the run and is recorded.
    let old = dir.path().join("old.jsonl");
    let text = std::fs::read_to_string(&shards[0]).unwrap();
    let (head, body) = text.split_once('\n').unwrap();
    let mut header: serde_json::Value = serde_json::from_str(head).unwrap();
    assert_eq!(header["format"], "scene-llm-eval-3");
    assert_eq!(header["episodes"], 14);
    header["format"] = "scene-llm-eval-2".into();
    header.as_object_mut().unwrap().remove("episodes");
    std::fs::write(&old, format!("{header}\n{body}")).unwrap();
    let run = eval(
        &old,
        &dir.path().join("o.json"),
        &["--shard", "0/2", "--resume"],
    );
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(String::from_utf8_lossy(&run.stdout).contains("resumed: 7 episodes"));
    let after = std::fs::read_to_string(&old).unwrap();
    let (head, rest) = after.split_once('\n').unwrap();
    let header: serde_json::Value = serde_json::from_str(head).unwrap();
    assert_eq!(
        (header["format"].as_str(), header["episodes"].as_u64()),
        (Some("scene-llm-eval-3"), Some(14))
    );
    assert_eq!(rest, body, "the episodes' lines are kept as they were");

    // A file from before the visibility rule was recorded says `builtin`: it was made under the
    // rendered rule and the scene rules of then, so neither rule resumes it.
    assert_eq!(header["env"], "builtin-rays");
    let mut header = header;
    header["env"] = "builtin".into();
    std::fs::write(&old, format!("{header}\n{rest}")).unwrap();
    for rule in ["rays", "rendered"] {
        let run = eval(
            &old,
            &dir.path().join("o.json"),
            &["--shard", "0/2", "--resume", "--visibility", rule],
        );
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(
            !run.status.success() && err.contains("--visibility"),
            "{rule}: {err}"
        );
    }
}

#[test]
fn a_foreign_or_corrupt_results_file_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("x.json");
    let foreign = dir.path().join("foreign.jsonl");
    std::fs::write(&foreign, "{\"hello\": 1}\n").unwrap();
    let run = eval(&foreign, &json, &["--resume"]);
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        err.contains("foreign.jsonl") && err.contains("header"),
        "{err}"
    );

    // A valid header, then a damaged complete line.
    let ok = dir.path().join("ok.jsonl");
    let run = scene_llm()
        .args([
            "eval",
            "--planner",
            "oracle",
            "--episodes",
            "1",
            "--results",
        ])
        .arg(&ok)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    // Another run's file (other options) is refused.
    let run = scene_llm()
        .args([
            "eval",
            "--planner",
            "oracle",
            "--episodes",
            "1",
            "--no-scene-update",
            "--resume",
            "--results",
        ])
        .arg(&ok)
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        err.contains("ok.jsonl") && err.contains("another run"),
        "{err}"
    );

    let mut text = std::fs::read_to_string(&ok).unwrap();
    text.push_str("{\"task\": 3}\n");
    std::fs::write(&ok, text).unwrap();
    let run = scene_llm()
        .args([
            "eval",
            "--planner",
            "oracle",
            "--episodes",
            "1",
            "--resume",
            "--results",
        ])
        .arg(&ok)
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("ok.jsonl") && err.contains("line 3"), "{err}");
}

#[test]
fn an_episode_log_replays_to_the_same_outcome_and_a_changed_one_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path().join("logs");
    let run = scene_llm()
        .args([
            "eval",
            "--planner",
            "oracle",
            "--episodes",
            "2",
            "--results",
        ])
        .arg(dir.path().join("r.jsonl"))
        .arg("--logs")
        .arg(&logs)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let mut files: Vec<_> = std::fs::read_dir(&logs)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "jsonl"))
        .collect();
    files.sort();
    // Two episode logs, and the run they belong to.
    assert_eq!(files.len(), 2);
    assert!(logs.join("run.json").exists());
    let frames = dir.path().join("frames");
    let run = scene_llm()
        .args(["replay", "--log"])
        .arg(&files[0])
        .arg("--frames")
        .arg(&frames)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success() && out.contains("same outcome"),
        "{out}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(frames.join("map.png").exists() && frames.join("frame_0000.png").exists());
    // The count it prints is the log's steps; the episode's path length also holds its
    // look-arounds, four turns each, which the log leaves out.
    let log = std::fs::read_to_string(&files[0]).unwrap();
    let steps = log
        .lines()
        .filter(|l| l.contains("\"kind\":\"step\""))
        .count();
    let result: serde_json::Value = serde_json::from_str(log.lines().last().unwrap()).unwrap();
    let path_len = result["result"]["path_len_agent"].as_u64().unwrap() as usize;
    assert!(
        out.contains(&format!(": {steps} logged actions re-executed")),
        "{out}"
    );
    assert!(
        path_len >= steps && (path_len - steps) % 4 == 0,
        "{path_len} vs {steps}"
    );
    if path_len > steps {
        assert!(
            out.contains(&format!("the episode took {path_len} steps")),
            "{out}"
        );
    }

    // Drop the last interaction from the log: the replay must notice the different outcome.
    let text = std::fs::read_to_string(&files[1]).unwrap();
    let mut kept: Vec<&str> = text.lines().collect();
    let last_step = kept
        .iter()
        .rposition(|l| l.contains("\"kind\":\"step\"") && l.contains("ToggleObjectOn"))
        .expect("a look-at episode ends with switching the lamp on");
    kept.remove(last_step);
    let changed = dir.path().join("changed.jsonl");
    std::fs::write(&changed, kept.join("\n") + "\n").unwrap();
    let run = scene_llm()
        .args(["replay", "--log"])
        .arg(&changed)
        .output()
        .unwrap();
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stdout).contains("DIFFERENT outcome"));
}

#[test]
fn an_episode_whose_scene_cannot_be_built_is_a_failure_and_the_run_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let text = bundled_text();
    let mut lines = text.lines();
    let good = lines.next().unwrap().to_string();
    let mut bad: serde_json::Value = serde_json::from_str(lines.next().unwrap()).unwrap();
    bad["scene"]["floor_plan"] = "FloorPlan999".into();
    let data = dir.path().join("two.jsonl");
    std::fs::write(&data, format!("{}\n{good}\n", bad)).unwrap();
    let results = dir.path().join("r.jsonl");
    let run = scene_llm()
        .args(["eval", "--planner", "oracle", "--data"])
        .arg(&data)
        .arg("--results")
        .arg(&results)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let rows: Vec<serde_json::Value> = std::fs::read_to_string(&results)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let broken: Vec<_> = rows
        .iter()
        .filter(|r| r["ended_because"].as_str().unwrap().starts_with("error:"))
        .collect();
    assert!(
        !broken.is_empty(),
        "the broken trajectory's episodes are recorded"
    );
    assert!(broken.iter().all(|r| r["success"] == false));
    assert!(
        broken[0]["ended_because"]
            .as_str()
            .unwrap()
            .contains("FloorPlan999"),
        "{}",
        broken[0]
    );
    assert!(rows.len() > broken.len(), "the good trajectory still ran");

    // --resume runs the errored episodes again (here they fail again), each counted once and
    // reported apart; --keep-errors keeps them as they are.
    let json = dir.path().join("r.json");
    let resume = |extra: &[&str]| {
        scene_llm()
            .args(["eval", "--planner", "oracle", "--resume", "--data"])
            .arg(&data)
            .arg("--results")
            .arg(&results)
            .arg("--json")
            .arg(&json)
            .args(extra)
            .output()
            .unwrap()
    };
    let lines = |p: &Path| std::fs::read_to_string(p).unwrap().lines().count();
    let before = lines(&results);
    let run = resume(&[]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert_eq!(
        lines(&results),
        before + broken.len(),
        "the errored ones ran again"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(summary["episodes"], rows.len());
    assert_eq!(summary["errors"], broken.len());
    assert!(String::from_utf8_lossy(&run.stdout).contains("ended in an error"));
    let run = resume(&["--keep-errors"]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert_eq!(lines(&results), before + broken.len(), "nothing ran again");
}

/// Empty episode sets are errors, and outputs are checked before any episode runs.
#[test]
fn empty_inputs_and_unwritable_outputs_stop_before_the_work() {
    let dir = tempfile::tempdir().unwrap();
    let results = dir.path().join("r.jsonl");
    let fails_with = |args: &[&str], says: &str| {
        let run = scene_llm().args(args).output().unwrap();
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(
            !run.status.success() && err.contains(says),
            "{args:?}: {err}"
        );
    };
    let r = results.to_str().unwrap();
    fails_with(
        &[
            "eval",
            "--planner",
            "oracle",
            "--episodes",
            "0",
            "--results",
            r,
        ],
        "--episodes 0 selects none",
    );
    assert!(!results.exists(), "no results file for an empty run");
    let empty = dir.path().join("empty.jsonl");
    std::fs::write(&empty, "").unwrap();
    fails_with(
        &[
            "eval",
            "--planner",
            "oracle",
            "--data",
            empty.to_str().unwrap(),
            "--results",
            r,
        ],
        "selects none",
    );
    fails_with(&["replay", "--limit", "0"], "no trajectories to replay");
    fails_with(
        &["plan", "--planner", "symbolic", "--episodes", "0"],
        "no episodes to plan",
    );
    // --json naming a folder is refused at once, not after every episode has run.
    let d = dir.path().to_str().unwrap();
    let start = Instant::now();
    fails_with(
        &["eval", "--planner", "oracle", "--results", r, "--json", d],
        "is a folder",
    );
    assert!(start.elapsed() < Duration::from_secs(20));
    assert!(!results.exists());
    fails_with(
        &["eval", "--planner", "oracle", "--results", d],
        "is a folder",
    );
    let file = dir.path().join("a-file");
    std::fs::write(&file, "x").unwrap();
    fails_with(
        &[
            "eval",
            "--planner",
            "oracle",
            "--results",
            r,
            "--logs",
            file.to_str().unwrap(),
        ],
        "is a file",
    );
    fails_with(
        &[
            "plan",
            "--planner",
            "symbolic",
            "--json",
            &format!("{}/x.json", file.display()),
        ],
        "is a file, not a folder",
    );
}

/// A fault that breaks every episode (here the semantic table) stops the run before its first
/// episode, with a non-zero exit and the file named, instead of scoring every episode failed.
#[test]
fn a_setup_error_stops_the_run_before_any_episode() {
    let dir = tempfile::tempdir().unwrap();
    let results = dir.path().join("r.jsonl");
    let run = scene_llm()
        .env("SCENE_LLM_SEMANTIC", dir.path().join("no-table.json"))
        .args(["eval", "--episodes", "2", "--results"])
        .arg(&results)
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("no-table.json"), "{err}");
    assert!(!results.exists(), "no episode was scored");
}

/// A log that cannot be written (a task name too long for a file name) fails its episode,
/// not the run; `train --checkpoint-every 0` is refused before any work (it once divided by
/// zero).
#[test]
fn a_log_that_cannot_be_written_fails_only_its_episode() {
    let dir = tempfile::tempdir().unwrap();
    let text = bundled_text();
    let mut lines = text.lines();
    let mut long: serde_json::Value = serde_json::from_str(lines.next().unwrap()).unwrap();
    long["task"] = format!("{}/{}", "x".repeat(300), "trial").into();
    let good = lines.next().unwrap();
    let data = dir.path().join("two.jsonl");
    std::fs::write(&data, format!("{long}\n{good}\n")).unwrap();
    let results = dir.path().join("r.jsonl");
    let run = scene_llm()
        .args(["eval", "--planner", "oracle", "--data"])
        .arg(&data)
        .arg("--results")
        .arg(&results)
        .arg("--logs")
        .arg(dir.path().join("logs"))
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let text = std::fs::read_to_string(&results).unwrap();
    let rows: Vec<serde_json::Value> = text
        .lines()
        .skip(1)
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let failed: Vec<_> = rows
        .iter()
        .filter(|r| {
            r["ended_because"]
                .as_str()
                .unwrap()
                .contains("writing its log")
        })
        .collect();
    assert!(!failed.is_empty(), "{text}");
    assert!(failed
        .iter()
        .all(|r| r["task"].as_str().unwrap().starts_with("xxx")));
    assert!(
        rows.len() > failed.len(),
        "the other trajectory's episodes ran and logged"
    );

    let run = scene_llm()
        .args(["train", "--checkpoint-every", "0", "--out"])
        .arg(dir.path().join("t"))
        .args(["--data"])
        .arg(&data)
        .output()
        .unwrap();
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("checkpoint-every"));
}

/// `--sample N`: each task type gets its share of N (within one, as largest remainders give),
/// the draw depends on the seed only, and the episodes keep the file's order.
#[test]
fn a_sample_is_stratified_by_task_type_and_reproducible() {
    use agent::eval::{selected_episodes, Selection};
    let data = agent::data::default_trajectories();
    let all = selected_episodes(&data, &Selection::default()).unwrap();
    let kind = |e: &envs::alfred::Episode| e.trajectory.task_type.clone().unwrap();
    let mut totals: std::collections::BTreeMap<String, usize> = Default::default();
    for e in &all {
        *totals.entry(kind(e)).or_default() += 1;
    }
    let pick = |n: usize, seed: u64| {
        selected_episodes(
            &data,
            &Selection {
                sample: Some(n),
                seed,
                ..Selection::default()
            },
        )
        .unwrap()
    };
    let names = |v: &[envs::alfred::Episode]| -> Vec<(String, usize)> {
        v.iter()
            .map(|e| (e.trajectory.task.clone(), e.repeat_idx))
            .collect()
    };
    let sample = pick(82, 0);
    assert_eq!(sample.len(), 82);
    let mut counts: std::collections::BTreeMap<String, usize> = Default::default();
    for e in &sample {
        *counts.entry(kind(e)).or_default() += 1;
    }
    for (t, &n) in &totals {
        let share = n as f64 * 82.0 / all.len() as f64;
        let got = counts.get(t).copied().unwrap_or(0) as f64;
        assert!(
            (got - share).abs() < 1.0,
            "{t}: {got} for a share of {share:.2}"
        );
    }
    // In the file's order, each once.
    let order: Vec<usize> = names(&sample)
        .iter()
        .map(|k| names(&all).iter().position(|a| a == k).unwrap())
        .collect();
    assert!(order.windows(2).all(|w| w[0] < w[1]));
    assert_eq!(names(&pick(82, 0)), names(&sample));
    assert_ne!(names(&pick(82, 1)), names(&sample));
    // One of each of the seven types in seven.
    let seven = pick(7, 0);
    let types: std::collections::BTreeSet<String> = seven.iter().map(kind).collect();
    assert_eq!(types.len(), 7);
    // More than there are: all of them.
    assert_eq!(pick(5000, 0).len(), all.len());
}
