//! The `scene-llm replay` command as a user runs it.

use std::io::Write;
use std::process::Command;

/// The `state.json` of a checkpoint folder's current set.
fn state_file(ckpt: &std::path::Path) -> std::path::PathBuf {
    let step = std::fs::read_to_string(ckpt.join("latest")).unwrap();
    ckpt.join(step.trim()).join("state.json")
}

fn scene_llm() -> Command {
    Command::new(env!("CARGO_BIN_EXE_scene-llm"))
}

#[test]
fn replay_writes_the_report_json() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("replay.json");
    let run = scene_llm()
        .args(["replay", "--limit", "5", "--json"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("replayed 5 trajectories"), "{stdout}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    for key in [
        "trajectories",
        "succeeded",
        "goal_conditions_met",
        "goal_conditions_total",
        "steps",
        "seconds",
        "failures",
    ] {
        assert!(report.get(key).is_some(), "missing {key} in {report}");
    }
    assert_eq!(report["trajectories"], 5);
    assert_eq!(report["succeeded"], 5);
    assert!(report["steps"].as_u64().unwrap() > 0);
}

#[test]
fn a_bad_line_is_reported_and_the_run_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("mixed.jsonl");
    let good = {
        let path = agent::data::default_trajectories();
        envs::alfred::read_records(&path).unwrap().remove(0).text
    };
    let mut f = std::fs::File::create(&data).unwrap();
    writeln!(f, "{good}\nnot json\n{good}").unwrap();
    let out = dir.path().join("replay.json");
    let run = scene_llm()
        .args(["replay", "--data"])
        .arg(&data)
        .arg("--json")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(report["trajectories"], 3);
    assert_eq!(report["succeeded"], 2);
    let failure = &report["failures"][0];
    assert_eq!(failure["action"], "load");
    let reason = failure["reason"].as_str().unwrap();
    assert!(
        reason.contains("mixed.jsonl") && reason.contains("line 2"),
        "{reason}"
    );
    assert!(String::from_utf8_lossy(&run.stderr).contains("line 2"));
}

#[test]
fn a_missing_data_file_is_a_clear_error() {
    let run = scene_llm()
        .args(["replay", "--data", "/nonexistent/train.jsonl.gz"])
        .output()
        .unwrap();
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("/nonexistent/train.jsonl.gz"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

/// Width and height from a PNG's IHDR chunk.
#[allow(clippy::unwrap_used)]
fn png_size(path: &std::path::Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[1..4], b"PNG", "{} is not a PNG", path.display());
    let be = |i: usize| u32::from_be_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    (be(16), be(20))
}

#[test]
fn render_writes_the_frames_and_the_scene_picture() {
    let dir = tempfile::tempdir().unwrap();
    let task = "look_at_obj_in_light-AlarmClock-None-DeskLamp-323/trial_T20190909_044715_250790";
    let run = scene_llm()
        .args(["render", "--task", task, "--step", "12", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    for name in ["rgb.png", "depth.png", "segmentation.png"] {
        assert_eq!(png_size(&dir.path().join(name)), (300, 300), "{name}");
    }
    let (w, h) = png_size(&dir.path().join("scene_voxels.png"));
    assert!(w > 50 && h > 50, "{w}×{h}");
    // An ambiguous name is refused with the candidates.
    let run = scene_llm()
        .args(["render", "--task", "Cabinet", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("match"));
}

#[test]
fn train_resumes_and_plan_reports_hlp() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("ckpt");
    let data = agent::data::default_trajectories();
    let train_with = |steps: &str, extra: &[&str]| {
        scene_llm()
            .args([
                "train",
                "--limit",
                "3",
                "--batch",
                "2",
                "--checkpoint-every",
                "2",
                "--steps",
                steps,
                "--data",
            ])
            .arg(&data)
            .args(extra)
            .arg("--out")
            .arg(&ckpt)
            .output()
            .unwrap()
    };
    let train = |steps: &str| train_with(steps, &[]);
    let run = train("2");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    // A checkpoint is a set in a step folder that `latest` names.
    assert_eq!(
        std::fs::read_to_string(ckpt.join("latest")).unwrap(),
        "step-0000002"
    );
    for f in [
        "llm.safetensors",
        "projector.safetensors",
        "optimizer.safetensors",
        "state.json",
        "tokenizer.json",
    ] {
        assert!(ckpt.join("step-0000002").join(f).exists(), "{f} missing");
    }
    for f in ["pairs-grounded.jsonl", "loss.png"] {
        assert!(ckpt.join(f).exists(), "{f} missing");
    }
    let run = train("4");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(String::from_utf8_lossy(&run.stderr).contains("at step 2"));
    // Saved at steps 2 and 4 (the ends of the two runs): both sets are kept.
    let mut sets: Vec<String> = std::fs::read_dir(&ckpt)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("step-"))
        .collect();
    sets.sort();
    assert_eq!(sets, ["step-0000002", "step-0000004"]);
    let csv = std::fs::read_to_string(ckpt.join("loss.csv")).unwrap();
    assert_eq!(
        csv.lines().count(),
        1 + 4,
        "one header and a row per step:\n{csv}"
    );
    // The checkpoint records its 3D tokens; resuming it on others is refused.
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(state_file(&ckpt)).unwrap()).unwrap();
    assert_eq!(state["tokens"]["choice"], "classes_first");
    assert_eq!(state["saw"], "grounded");
    let run = train_with("6", &["--saw", "plain"]);
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("--saw"));
    let run = train_with("6", &["--goal-tokens"]);
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("--goal-tokens"));
    let run = train_with("6", &["--tokens", "coarse"]);
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains("state.json")
            && stderr.contains("--tokens")
            && stderr.contains("paper (0.18 m grid")
            && stderr.contains("coarse (0.5 m grid")
            && !stderr.contains("TokenRecipe"),
        "{stderr}"
    );
    // The same --steps again trains nothing, and says so.
    let run = train("4");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success() && stdout.contains("nothing to train"),
        "{stdout}"
    );
    // A pause short of the schedule checkpoints where it stops.
    let run = train_with("8", &["--until", "5"]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(state_file(&ckpt)).unwrap()).unwrap();
    assert_eq!(state["step"], 5);
    assert_eq!(state["train"]["total_steps"], 8);
    // A resumed run keeps its learning rate unless --lr changes it, which it says.
    let lr_of = || -> f64 {
        let state: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(state_file(&ckpt)).unwrap()).unwrap();
        state["train"]["learning_rate"].as_f64().unwrap()
    };
    assert_eq!(lr_of(), 1e-3);
    let run = train_with("8", &["--until", "6", "--lr", "5e-4"]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        run.status.success()
            && stderr.contains("peak learning rate 0.0005 (--lr) instead of the 0.001"),
        "{stderr}"
    );
    assert_eq!(lr_of(), 5e-4);
    let run = train_with("8", &["--until", "7"]);
    assert!(run.status.success() && !String::from_utf8_lossy(&run.stderr).contains("--lr"));
    assert_eq!(lr_of(), 5e-4);

    let out = dir.path().join("hlp.json");
    let run = scene_llm()
        .args(["plan", "--episodes", "6", "--checkpoint"])
        .arg(&ckpt)
        .arg("--json")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(
        report["episodes"], 6,
        "two trajectories of three annotations"
    );
    let hlp = report["hlp_accuracy"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&hlp));
    let params = report["parameters_accuracy"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&params));
    let by = report["by_task_type"].as_object().unwrap();
    let counted: u64 = by.values().map(|s| s["episodes"].as_u64().unwrap()).sum();
    assert_eq!(counted, 6);

    // The text-only ablation runs the same checkpoint without 3D tokens.
    let run = scene_llm()
        .args([
            "plan",
            "--planner",
            "text-only",
            "--episodes",
            "3",
            "--checkpoint",
        ])
        .arg(&ckpt)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(String::from_utf8_lossy(&run.stdout).contains("static HLP"));

    // The symbolic planner needs no checkpoint; a missing checkpoint is a clear error.
    let run = scene_llm()
        .args(["plan", "--planner", "symbolic", "--episodes", "6", "--json"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(String::from_utf8_lossy(&run.stdout).contains("static HLP"));
    // The templates plan from the task's parameters, so they name every one of them.
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(report["parameters_accuracy"], 1.0);
    let missing = dir.path().join("no-such-checkpoint");
    let run = scene_llm()
        .args(["plan", "--episodes", "6", "--checkpoint"])
        .arg(&missing)
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        err.contains("no-such-checkpoint") && err.contains("state.json"),
        "{err}"
    );
}

/// `plan --goals`: the reworded episodes under both wordings, and a broken file named with its line.
#[test]
fn plan_reads_reworded_goals_beside_the_original_words() {
    let dir = tempfile::tempdir().unwrap();
    let goals = dir.path().join("goals.jsonl");
    // Two rewordings of the first bundled trajectory's annotations (valid_seen's first line).
    let first = "look_at_obj_in_light-AlarmClock-None-DeskLamp-323/trial_T20190909_044715_250790";
    std::fs::write(
        &goals,
        format!(
            "{{\"task\":\"{first}\",\"repeat_idx\":0,\"paraphrase\":\"under the lamp, check the clock\"}}\n\
             {{\"task\":\"{first}\",\"repeat_idx\":1,\"paraphrase\":\"inspect the alarm clokc by lamplight\"}}\n"
        ),
    )
    .unwrap();
    let out = dir.path().join("hlp.json");
    let run = scene_llm()
        .args(["plan", "--planner", "symbolic", "--goals"])
        .arg(&goals)
        .arg("--json")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(report["episodes"], 2);
    assert_eq!(report["wording"]["original"]["episodes"], 2);
    // The templates do not read words: both wordings plan alike.
    assert_eq!(
        report["hlp_accuracy"],
        report["wording"]["original"]["hlp_accuracy"]
    );
    // Words as the decoder splits them: the comma counts.
    assert_eq!(report["wording"]["words"], 7 + 6);

    std::fs::write(&goals, "{\"task\": 3}\n").unwrap();
    let run = scene_llm()
        .args(["plan", "--planner", "symbolic", "--goals"])
        .arg(&goals)
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("goals.jsonl line 1"), "{err}");
}

/// A model that reads the goal as goal tokens, from `train --goal-tokens` to `plan` and
/// `describe`, with the loop's own queries in its data.
#[test]
fn a_goal_token_model_trains_plans_and_describes() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("ckpt");
    let run = scene_llm()
        .args([
            "train",
            "--limit",
            "2",
            "--batch",
            "2",
            "--steps",
            "2",
            "--goal-tokens",
            "--goal-parse",
        ])
        .args(["--loop-steps", "3", "--data"])
        .arg(agent::data::default_trajectories())
        .arg("--out")
        .arg(&ckpt)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(state_file(&ckpt)).unwrap()).unwrap();
    assert_eq!(state["goal_dim"], 384);
    assert_eq!(state["goal_parse"], true);
    assert!(state_file(&ckpt)
        .with_file_name("goal_projector.safetensors")
        .exists());
    for f in [
        "goals.json",
        "loop-grounded-3.jsonl",
        "goal_parser.json",
        "goal_parser.safetensors",
    ] {
        assert!(ckpt.join(f).exists(), "{f} missing");
    }
    // Three loop queries per trajectory, their prompts holding the goal words (taken out when
    // training reads them as goal tokens).
    let loop_pairs = std::fs::read_to_string(ckpt.join("loop-grounded-3.jsonl")).unwrap();
    assert_eq!(loop_pairs.lines().count(), 2 * 3);
    assert!(loop_pairs.lines().all(|l| l.contains("Task: ")));
    let out = dir.path().join("hlp.json");
    let run = scene_llm()
        .args(["plan", "--episodes", "3", "--checkpoint"])
        .arg(&ckpt)
        .args(["--goals", "../data/paraphrases/valid_seen.jsonl", "--json"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    // WordPiece spells every reworded goal of the first trajectory.
    assert_eq!(report["wording"]["unknown_words"], 0);
    assert!(report["episodes"].as_u64().unwrap() >= 1);
    let parsed = report["goal_parse_accuracy"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&parsed), "{parsed}");
    // The parser reads goal tokens: without them it is refused before any work.
    let run = scene_llm()
        .args(["train", "--goal-parse", "--steps", "1", "--out"])
        .arg(dir.path().join("refused"))
        .output()
        .unwrap();
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("--goal-tokens"));
    let run = scene_llm()
        .args(["describe", "--limit", "1", "--checkpoint"])
        .arg(&ckpt)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(String::from_utf8_lossy(&run.stdout).contains("on 2 frames (grounded texts)"));
}

/// The cached pairs are keyed by what made them: another `--limit` builds them again.
#[test]
fn a_cache_made_from_other_inputs_is_rebuilt() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ckpt");
    let train = |limit: &str, steps: &str| {
        scene_llm()
            .args(["train", "--batch", "2", "--limit", limit, "--steps", steps])
            .arg("--data")
            .arg(agent::data::default_trajectories())
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap()
    };
    let pairs = || {
        std::fs::read_to_string(out.join("pairs-grounded.jsonl"))
            .unwrap()
            .lines()
            .count()
    };
    let run = train("2", "1");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let two = pairs();
    assert!(out.join("pairs-grounded.key.json").exists());
    let run = train("1", "2");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(String::from_utf8_lossy(&run.stderr).contains("other inputs"));
    assert!(
        pairs() < two,
        "{} pairs from one trajectory, {two} from two",
        pairs()
    );
    // The same inputs again: the cache stands.
    let run = train("1", "3");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(!String::from_utf8_lossy(&run.stderr).contains("other inputs"));
}

/// `scene-llm … | head -1`: the reader goes away; the program ends quietly with SIGPIPE's
/// status (141), not a panic (101).
#[test]
fn a_closed_pipe_ends_the_program_quietly() {
    use std::io::BufRead;
    let mut child = scene_llm()
        .args(["plan", "--planner", "symbolic", "--verbose"])
        // All 820 episodes: far more than a pipe's 64 kB buffer, so the writer is still
        // writing when the reader goes away, however loaded the machine.
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut out = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut first = String::new();
    out.read_line(&mut first).unwrap();
    drop(out);
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(141), "first line: {first}");
}

/// `demo --goal`: an empty goal is refused; a typed one is shown beside the task it is judged
/// on.
#[test]
fn a_demo_with_a_typed_goal_says_what_success_is_judged_on() {
    let run = scene_llm()
        .args(["demo", "--task", "Mug-None-Cabinet-26", "--goal", "  "])
        .output()
        .unwrap();
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("--goal is empty"));
    let run = scene_llm()
        .args([
            "demo",
            "--task",
            "Mug-None-Cabinet-26",
            "--planner",
            "oracle",
        ])
        .args(["--goal", "put the mug in the fridge"])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&run.stdout);
    assert!(
        out.contains("success is judged on this trajectory's task, pick_heat_then_place_in_recep"),
        "{out}"
    );
}

/// `scene-llm chart DIR` redraws a folder's training curve from its CSVs; a folder without
/// them is a clear error naming the file.
#[test]
fn chart_draws_a_folders_training_curve() {
    let dir = tempfile::tempdir().unwrap();
    let mut loss = String::from("step,loss,lr\n");
    for s in 1..=40 {
        loss.push_str(&format!("{s},{},0.001\n", 3.0 / s as f64));
    }
    std::fs::write(dir.path().join("loss.csv"), loss).unwrap();
    std::fs::write(dir.path().join("valid.csv"), "step,loss\n20,0.4\n40,0.2\n").unwrap();
    let run = scene_llm().arg("chart").arg(dir.path()).output().unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let (w, h) = png_size(&dir.path().join("loss.png"));
    assert_eq!(w, 720);
    assert!(h > 360, "the legend below the plot: {h}");
    let empty = tempfile::tempdir().unwrap();
    let run = scene_llm().arg("chart").arg(empty.path()).output().unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && stderr.contains("loss.csv: no such file"),
        "{stderr}"
    );
}
