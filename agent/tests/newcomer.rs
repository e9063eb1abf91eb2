//! A newcomer's first hour with the real binary: README's commands in order, a binary away from
//! its build folder, resume identity, Ctrl-C, refused flag combinations and plain messages.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn binary() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_scene-llm"))
}

fn scene_llm() -> Command {
    Command::new(binary())
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn ok(o: Output) -> String {
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    t
}

fn fails(o: Output, wanted: &[&str]) -> String {
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(!o.status.success(), "succeeded: {}", text(&o));
    for w in wanted {
        assert!(err.contains(w), "no {w:?} in: {err}");
    }
    assert!(!err.contains("panicked"), "{err}");
    err
}

/// The lines of README's "Your first hour" block, comments dropped.
fn first_hour_commands() -> Vec<String> {
    let readme =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../README.md"))
            .unwrap();
    let section = readme
        .split("## Your first hour")
        .nth(1)
        .expect("README has a first-hour section");
    let block = section.split("```sh\n").nth(1).unwrap();
    let block = block.split("```").next().unwrap();
    block
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(str::to_string)
        .collect()
}

/// README's first-hour commands, run in the order README gives them from an empty folder, each
/// succeeds and does what its comment says.
#[test]
fn the_first_hour_in_readme_works_when_copied_in_order() {
    let dir = tempfile::tempdir().unwrap();
    let bin_dir = binary().parent().unwrap().to_path_buf();
    let path = format!(
        "{}:{}",
        bin_dir.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let commands = first_hour_commands();
    assert!(commands.len() >= 10, "{commands:?}");
    let mut outputs = Vec::new();
    for line in &commands {
        assert!(line.starts_with("scene-llm "), "{line}");
        let out = Command::new("sh")
            .arg("-c")
            .arg(line)
            .current_dir(dir.path())
            .env("PATH", &path)
            .output()
            .unwrap();
        let t = text(&out);
        assert!(out.status.success(), "`{line}` failed:\n{t}");
        outputs.push((line.clone(), t));
    }
    let output_of = |start: &str| -> &str {
        &outputs
            .iter()
            .find(|(l, _)| l.starts_with(start))
            .unwrap_or_else(|| panic!("README runs no `{start}`"))
            .1
    };
    assert!(output_of("scene-llm paths").contains("Scene-LLM checkpoint"));
    assert!(output_of("scene-llm tasks").contains("pick_heat_then_place_in_recep-Apple"));
    // The demo task is one the bundled model solves, and so does the oracle.
    let demos: Vec<&(String, String)> = outputs
        .iter()
        .filter(|(l, _)| l.starts_with("scene-llm demo"))
        .collect();
    assert_eq!(demos.len(), 3);
    for (line, out) in &demos[..2] {
        assert!(out.contains("\nSUCCESS: 3/3"), "`{line}`:\n{out}");
        assert!(out.contains("Next-step: PickupObject apple"), "{out}");
    }
    assert!(demos[2]
        .1
        .contains("success is judged on this trajectory's task"));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("runs/first.json")).unwrap())
            .unwrap();
    assert_eq!(summary["command"], "eval");
    assert_eq!(summary["episodes"], 7);
    // One episode of each of the seven task types, each a flat row.
    let by = summary["by_task_type"].as_object().unwrap();
    assert_eq!(by.len(), 7);
    assert!(by.values().all(|row| row.get("by_task_type").is_none()
        && row.get("command").is_none()
        && row["episodes"] == 1));
    assert!(output_of("scene-llm replay").contains("same outcome"));
    assert!(dir.path().join("runs/frames/map.png").exists());
    assert!(dir.path().join("runs/pictures/rgb.png").exists());
    let plan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("runs/plan.json")).unwrap())
            .unwrap();
    assert_eq!(plan["command"], "plan");
    assert_eq!(plan["episodes"], 7);
    assert!(output_of("scene-llm plan").contains("predicted:"));
}

/// A binary away from its build folder finds the bundled files beside itself (here
/// `share/scene-llm/data`), says so in `paths`, and runs `eval` and `demo` from another folder.
#[test]
fn a_binary_away_from_its_build_folder_finds_its_data() {
    let root = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR")).unwrap();
    let bin = root.path().join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let exe = bin.join("scene-llm");
    std::fs::hard_link(binary(), &exe)
        .or_else(|_| std::fs::copy(binary(), &exe).map(|_| ()))
        .unwrap();
    let share = root.path().join("share/scene-llm");
    std::fs::create_dir_all(&share).unwrap();
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data");
    std::os::unix::fs::symlink(data.canonicalize().unwrap(), share.join("data")).unwrap();
    let elsewhere = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        let mut c = Command::new(&exe);
        c.args(args).current_dir(elsewhere.path());
        for var in [
            "SCENE_LLM_DATA",
            "SCENE_LLM_MODEL",
            "SCENE_LLM_SEMANTIC",
            "SCENE_LLM_ENCODER",
        ] {
            c.env_remove(var);
        }
        c.output().unwrap()
    };
    let paths = ok(run(&["paths"]));
    let beside = share.join("data").display().to_string();
    assert_eq!(paths.matches("beside the executable").count(), 4, "{paths}");
    assert_eq!(paths.matches(&beside).count(), 4, "{paths}");
    let out = ok(run(&[
        "eval",
        "--planner",
        "oracle",
        "--episodes",
        "2",
        "--results",
        "r.jsonl",
    ]));
    assert!(out.contains("all "), "{out}");
    let out = ok(run(&[
        "demo",
        "--task",
        "pick_heat_then_place_in_recep-Apple-None-DiningTable-26",
        "--repeat",
        "1",
    ]));
    assert!(out.contains("SUCCESS"), "{out}");
}

/// A missing bundle names where it looked and what points at one.
#[test]
fn a_missing_bundle_says_where_it_looked_and_what_to_set() {
    fails(
        scene_llm()
            .args(["eval", "--planner", "scene-llm", "--episodes", "1"])
            .env("SCENE_LLM_MODEL", "/nonexistent/model")
            .output()
            .unwrap(),
        &[
            "/nonexistent/model",
            "$SCENE_LLM_MODEL names a path that does not exist",
        ],
    );
    let err = fails(
        scene_llm()
            .args([
                "eval",
                "--episodes",
                "1",
                "--checkpoint",
                "/nonexistent/model",
            ])
            .output()
            .unwrap(),
        &["/nonexistent/model/state.json"],
    );
    // Each cause once.
    assert_eq!(err.matches("No such file").count(), 1, "{err}");
    let err = fails(
        scene_llm()
            .args(["render", "--task", "x", "--out", "/tmp"])
            .env("SCENE_LLM_SEMANTIC", "/nonexistent/table.json")
            .output()
            .unwrap(),
        &["/nonexistent/table.json"],
    );
    assert!(!err.contains(".."), "{err}");
}

/// Resume identity: the same file under a relative and an absolute name is the same run; another
/// shard, sample, option or content of the data is another, named in words.
#[test]
fn resume_identity_is_canonical_and_a_refusal_names_what_differs() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("vs.jsonl.gz");
    std::fs::copy(agent::data::default_trajectories(), &data).unwrap();
    let eval = |data: &str, extra: &[&str]| {
        scene_llm()
            .args(["eval", "--planner", "oracle", "--data", data, "--results"])
            .arg("r.jsonl")
            .args(extra)
            .current_dir(dir.path())
            .output()
            .unwrap()
    };
    let absolute = data.display().to_string();
    ok(eval("vs.jsonl.gz", &["--episodes", "2"]));
    ok(eval(&absolute, &["--episodes", "3", "--resume"]));
    let err = fails(
        eval(
            &absolute,
            &["--episodes", "3", "--resume", "--shard", "0/2"],
        ),
        &["--shard: 0/2 here, no shard in the file"],
    );
    assert!(!err.contains("LoopOptions") && !err.contains('{'), "{err}");
    fails(
        eval(
            &absolute,
            &["--episodes", "3", "--resume", "--no-egocentric-update"],
        ),
        &["the egocentric update", "off here, on in the file"],
    );
    // The same path with other content.
    let text = std::fs::read(&data).unwrap();
    let mut records: Vec<u8> = Vec::new();
    std::io::Read::read_to_end(&mut flate2::read::GzDecoder::new(&text[..]), &mut records).unwrap();
    let first_lines: Vec<&[u8]> = records.split(|&b| b == b'\n').take(5).collect();
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    std::io::Write::write_all(&mut gz, &first_lines.join(&b'\n')).unwrap();
    std::fs::write(&data, gz.finish().unwrap()).unwrap();
    fails(
        eval(&absolute, &["--episodes", "3", "--resume"]),
        &["the episodes' content (digest)"],
    );
}

/// Ctrl-C stops an evaluation between episodes with exit 130 and prints the command that goes
/// on; that command finishes the run with every episode once.
#[test]
fn ctrl_c_stops_an_evaluation_and_prints_how_to_resume() {
    let dir = tempfile::tempdir().unwrap();
    let results = dir.path().join("r.jsonl");
    let child = scene_llm()
        .args([
            "eval",
            "--planner",
            "oracle",
            "--episodes",
            "60",
            "--workers",
            "1",
            "--results",
        ])
        .arg(&results)
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Wait for the header and two episodes.
    let start = std::time::Instant::now();
    while std::fs::read_to_string(&results)
        .map(|t| t.lines().count())
        .unwrap_or(0)
        < 3
    {
        assert!(start.elapsed().as_secs() < 120, "no episode finished");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(130), "{err}");
    let resume = err
        .lines()
        .skip_while(|l| !l.contains("Resume with:"))
        .nth(1)
        .unwrap_or_else(|| panic!("no resume command in: {err}"))
        .trim()
        .to_string();
    assert!(resume.ends_with("--resume"), "{resume}");
    let kept = std::fs::read_to_string(&results).unwrap().lines().count() - 1;
    assert!(kept < 60, "{kept} episodes: the run did not stop");
    let out = Command::new("sh").arg("-c").arg(&resume).output().unwrap();
    let t = ok(out);
    assert!(t.contains(&format!("resumed: {kept} episodes")), "{t}");
    let lines = std::fs::read_to_string(&results).unwrap();
    let mut seen = std::collections::HashSet::new();
    for line in lines.lines().skip(1) {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        assert!(seen.insert((v["task"].to_string(), v["repeat_idx"].to_string())));
    }
    assert_eq!(seen.len(), 60);
}

/// Logs of one run are never overwritten by another, nor by a fresh run like it.
#[test]
fn a_logs_folder_belongs_to_one_run() {
    let dir = tempfile::tempdir().unwrap();
    let logs = dir.path().join("logs");
    let eval = |results: &str, extra: &[&str]| {
        let episodes = if extra.contains(&"--resume") {
            "2"
        } else {
            "1"
        };
        scene_llm()
            .args([
                "eval",
                "--planner",
                "oracle",
                "--episodes",
                episodes,
                "--results",
            ])
            .arg(dir.path().join(results))
            .arg("--logs")
            .arg(&logs)
            .args(extra)
            .output()
            .unwrap()
    };
    ok(eval("a.jsonl", &[]));
    fails(eval("b.jsonl", &[]), &["holds the logs of an earlier run"]);
    fails(
        eval("c.jsonl", &["--no-scene-update"]),
        &["holds the logs of another run", "the scene update"],
    );
    // Its own run resumes into it.
    ok(eval("a.jsonl", &["--resume"]));
    let names: Vec<String> = std::fs::read_dir(&logs)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 3, "{names:?}");
}

/// Flags that would be ignored are refused, and training says when there is nothing to do.
#[test]
fn ignored_combinations_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    fails(
        scene_llm()
            .args(["replay", "--frames"])
            .arg(dir.path())
            .output()
            .unwrap(),
        &["--log"],
    );
    fails(
        scene_llm()
            .args([
                "render",
                "--task",
                "Apple-None-DiningTable-26",
                "--step",
                "3",
            ])
            .args(["--interactions", "--out"])
            .arg(dir.path())
            .output()
            .unwrap(),
        &["--interactions"],
    );
    fails(
        scene_llm()
            .args(["plan", "--planner", "symbolic", "--beam", "2"])
            .output()
            .unwrap(),
        &["--beam does not apply to --planner symbolic"],
    );
    fails(
        scene_llm()
            .args([
                "plan",
                "--planner",
                "symbolic",
                "--goal-parser-from",
                "data/model",
            ])
            .output()
            .unwrap(),
        &["--goal-parser-from does not apply to --planner symbolic"],
    );
    fails(
        scene_llm()
            .args(["eval", "--planner", "oracle", "--checkpoint", "data/model"])
            .output()
            .unwrap(),
        &["--checkpoint does not apply to --planner oracle"],
    );
    fails(
        scene_llm()
            .args(["eval", "--episodes", "3", "--sample", "3"])
            .output()
            .unwrap(),
        &["--sample"],
    );
    fails(
        scene_llm().args(["eval", "--seed", "3"]).output().unwrap(),
        &["--sample"],
    );
}

/// Messages in plain words: an existing file where a folder is wanted, a misspelt task with the
/// nearest names, and `tasks` listing them.
#[test]
fn messages_say_what_is_wrong_in_plain_words() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, "x").unwrap();
    let err = fails(
        scene_llm()
            .args(["render", "--task", "Apple-None-DiningTable-26", "--out"])
            .arg(&file)
            .output()
            .unwrap(),
        &["is a file; give a folder"],
    );
    assert!(!err.contains("os error"), "{err}");
    fails(
        scene_llm()
            .args(["eval", "--planner", "oracle", "--results"])
            .arg(dir.path())
            .output()
            .unwrap(),
        &["is a folder; give a file name"],
    );
    fails(
        scene_llm()
            .args([
                "demo",
                "--task",
                "pick_heat_then_place_in_recep-Apple-None-DiningTabel-26",
            ])
            .output()
            .unwrap(),
        &[
            "did you mean",
            "pick_heat_then_place_in_recep-Apple-None-DiningTable-26",
            "scene-llm tasks",
        ],
    );
    let out = ok(scene_llm()
        .args(["tasks", "pick_two_obj_and_place-KeyChain"])
        .output()
        .unwrap());
    assert!(
        out.contains("pick_two_obj_and_place-KeyChain-None-Shelf-207"),
        "{out}"
    );
    fails(
        scene_llm()
            .args(["tasks", "no-such-task-at-all"])
            .output()
            .unwrap(),
        &["no task in"],
    );
}
