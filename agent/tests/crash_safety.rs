//! What survives a kill, and what a second writer sees: the real binary, SIGKILLed at many
//! points of an evaluation, resumed each time, must end with the metrics of an uninterrupted
//! run, every episode once.

use std::collections::HashSet;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn scene_llm() -> Command {
    Command::new(env!("CARGO_BIN_EXE_scene-llm"))
}

const EPISODES: usize = 24;

fn eval_args(results: &Path, episodes: usize) -> Command {
    let mut c = scene_llm();
    c.args([
        "eval",
        "--planner",
        "oracle",
        "--workers",
        "1",
        "--episodes",
    ])
    .arg(episodes.to_string())
    .arg("--results")
    .arg(results);
    c
}

fn ok(run: &Output) {
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
}

fn summary(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Complete lines of a file.
fn lines(path: &Path) -> usize {
    std::fs::read_to_string(path).map_or(0, |s| s.matches('\n').count())
}

/// The episodes a results file holds, each as (task, repeat_idx), in file order.
fn episodes_in(path: &Path) -> Vec<(String, u64)> {
    let text = std::fs::read_to_string(path).unwrap();
    // Complete lines only: a kill may leave the last one short.
    text.split_inclusive('\n')
        .filter(|l| l.ends_with('\n'))
        .skip(1)
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            (
                v["task"].as_str().unwrap().to_string(),
                v["repeat_idx"].as_u64().unwrap(),
            )
        })
        .collect()
}

#[test]
fn kills_at_many_points_lose_nothing_and_count_nothing_twice() {
    let dir = tempfile::tempdir().unwrap();
    let whole_json = dir.path().join("whole.json");
    ok(&eval_args(&dir.path().join("whole.jsonl"), EPISODES)
        .arg("--json")
        .arg(&whole_json)
        .output()
        .unwrap());

    // Kill at start-up (three delays), then once a run has added an episode, at a delay
    // after it that varies, so the kills fall inside start-up, the resume, episodes and
    // appends; resume each time.
    let cut = dir.path().join("cut.jsonl");
    let mut kills = 0;
    for k in 0..(EPISODES as u64 + 3) {
        let before = if cut.exists() {
            episodes_in(&cut).len()
        } else {
            0
        };
        let mut child = eval_args(&cut, EPISODES)
            .arg("--resume")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        if k < 3 {
            std::thread::sleep(Duration::from_millis(10 * k));
        } else {
            let start = Instant::now();
            while child.try_wait().unwrap().is_none()
                && start.elapsed() < Duration::from_secs(60)
                && (!cut.exists() || lines(&cut) < 1 + before + 1)
            {
                std::thread::sleep(Duration::from_millis(2));
            }
            std::thread::sleep(Duration::from_millis(7 * (k % 5)));
        }
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap(); // SIGKILL on Unix
            kills += 1;
        }
        child.wait().unwrap();
        // Whatever the kill interrupted, the complete lines are each episode once.
        if cut.exists() {
            let seen = episodes_in(&cut);
            let unique: HashSet<_> = seen.iter().collect();
            assert_eq!(unique.len(), seen.len(), "after kill {k}: {seen:?}");
        }
    }
    assert!(
        kills >= 20,
        "only {kills} runs were still going when killed"
    );
    let cut_json = dir.path().join("cut.json");
    ok(&eval_args(&cut, EPISODES)
        .arg("--resume")
        .arg("--json")
        .arg(&cut_json)
        .output()
        .unwrap());
    assert_eq!(episodes_in(&cut).len(), EPISODES);
    assert_eq!(summary(&cut_json), summary(&whole_json));
}

#[test]
fn a_second_writer_is_refused_and_the_first_run_ends_whole() {
    let dir = tempfile::tempdir().unwrap();
    let results = dir.path().join("r.jsonl");
    let mut first = eval_args(&results, 14)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while !results.exists() && start.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(5));
    }
    for extra in [&["--resume"][..], &[]] {
        let second = eval_args(&results, 14).args(extra).output().unwrap();
        assert!(!second.status.success());
        let err = String::from_utf8_lossy(&second.stderr);
        assert!(
            err.contains("r.jsonl") && err.contains(&format!("process {}", first.id())),
            "{extra:?}: {err}"
        );
    }
    assert!(first.wait().unwrap().success());
    assert_eq!(episodes_in(&results).len(), 14);
}

#[test]
fn a_repeated_episode_counts_once_and_merge_may_write_over_an_input() {
    let dir = tempfile::tempdir().unwrap();
    let results = dir.path().join("r.jsonl");
    let json = dir.path().join("r.json");
    ok(&eval_args(&results, 3)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap());
    let before = summary(&json);
    // A line written twice (an older build's resume beside a running eval did this), and a
    // last line cut short.
    let text = std::fs::read_to_string(&results).unwrap();
    let second = text.lines().nth(1).unwrap().to_string();
    std::fs::write(
        &results,
        format!("{text}{second}\n{}", &second[..second.len() / 2]),
    )
    .unwrap();
    ok(&eval_args(&results, 3)
        .arg("--resume")
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap());
    assert_eq!(summary(&json), before);
    assert_eq!(summary(&json)["episodes"], 3);
    // The cut-short line is gone; the complete ones were not rewritten.
    let after = std::fs::read_to_string(&results).unwrap();
    assert_eq!(after, format!("{text}{second}\n"));

    // merge --out one of its inputs: written whole, each episode once.
    let run = scene_llm()
        .arg("merge")
        .arg(&results)
        .arg("--out")
        .arg(&results)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    ok(&run);
    assert_eq!(episodes_in(&results).len(), 3);
    assert_eq!(summary(&json), before);

    // merge over its input, SIGKILLed at 24 moments: the file is always the whole of it.
    let whole = std::fs::read_to_string(&results).unwrap();
    for k in 0..24u64 {
        let mut child = scene_llm()
            .arg("merge")
            .arg(&results)
            .arg("--out")
            .arg(&results)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_micros(500 * k));
        let _ = child.kill();
        child.wait().unwrap();
        assert_eq!(
            std::fs::read_to_string(&results).unwrap(),
            whole,
            "kill {k}"
        );
    }
}

/// Train with a checkpoint at every step, SIGKILLed at 20 points (during start-up, steps and
/// saves), resumed each time: the weights end as an uninterrupted run's, bit for bit.
#[test]
fn a_killed_training_resumes_to_the_same_weights() {
    let dir = tempfile::tempdir().unwrap();
    const STEPS: usize = 10;
    let train = |out: &Path| {
        let mut c = scene_llm();
        c.args([
            "train",
            "--limit",
            "2",
            "--batch",
            "2",
            "--checkpoint-every",
            "1",
        ])
        .arg("--steps")
        .arg(STEPS.to_string())
        .arg("--data")
        .arg(agent::data::default_trajectories())
        .arg("--out")
        .arg(out);
        c
    };
    let whole = dir.path().join("whole");
    ok(&train(&whole).output().unwrap());
    let cut = dir.path().join("cut");
    // The generated pairs are cached by the first run; kill the later ones.
    let rows = |p: &Path| {
        std::fs::read_to_string(p.join("loss.csv")).map_or(0, |t| {
            t.lines()
                .filter(|l| {
                    l.split(',')
                        .next()
                        .is_some_and(|s| s.parse::<u32>().is_ok())
                })
                .count()
        })
    };
    let mut kills = 0;
    for k in 0..60u64 {
        if kills >= 22 {
            break;
        }
        let before = rows(&cut);
        let mut child = train(&cut)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        if k % 3 == 0 {
            // Start-up: reading the data, the cached pairs, the last set.
            std::thread::sleep(Duration::from_millis(40 * (k % 9)));
        } else {
            let start = Instant::now();
            while child.try_wait().unwrap().is_none()
                && start.elapsed() < Duration::from_secs(120)
                && rows(&cut) <= before
            {
                std::thread::sleep(Duration::from_millis(2));
            }
            // Just after a step's row: inside its checkpoint save, or a little later.
            std::thread::sleep(Duration::from_millis(4 * (k % 7)));
        }
        if child.try_wait().unwrap().is_none() {
            child.kill().unwrap();
            kills += 1;
        }
        child.wait().unwrap();
    }
    assert!(kills >= 20, "only {kills} kills landed mid-run");
    ok(&train(&cut).output().unwrap());
    let params = |p: &Path| {
        planner::model::SceneLlmModel::load(p)
            .unwrap()
            .parameters()
            .unwrap()
    };
    // One header and one row per step, however many kills came between.
    let csv = std::fs::read_to_string(cut.join("loss.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + STEPS, "{csv}");
    assert_eq!(
        csv,
        std::fs::read_to_string(whole.join("loss.csv")).unwrap()
    );
    assert!(params(&whole) == params(&cut), "resumed weights differ");
}

/// A tmpfs mounted for one test, unmounted when dropped.
struct SmallDisk(std::path::PathBuf);

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

/// A disk that fills up mid-run: the run stops with an error naming the file, and what it
/// finished is intact (a resume elsewhere completes it to the uninterrupted metrics). Needs
/// root to mount a tmpfs; elsewhere it says so and checks nothing.
#[test]
fn a_full_disk_stops_the_run_and_keeps_what_it_finished() {
    let dir = tempfile::tempdir().unwrap();
    let mnt = dir.path().join("small");
    std::fs::create_dir(&mnt).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=12k", "tmpfs"])
        .arg(&mnt)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !mounted {
        eprintln!("skipped: cannot mount a tmpfs here (not root)");
        return;
    }
    let disk = SmallDisk(mnt.clone());
    let results = mnt.join("r.jsonl");
    let run = eval_args(&results, EPISODES).output().unwrap();
    assert!(!run.status.success(), "{EPISODES} episodes fit in 12 kB?");
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        err.contains("r.jsonl") && err.contains("No space left"),
        "{err}"
    );
    let kept = episodes_in(&results);
    assert!(!kept.is_empty() && kept.len() < EPISODES, "{}", kept.len());
    // Moved to a disk with room, it resumes to the metrics of an uninterrupted run.
    let moved = dir.path().join("r.jsonl");
    std::fs::copy(&results, &moved).unwrap();
    // Episode logs on the full disk stop the run too, instead of failing every episode.
    std::fs::remove_file(&results).unwrap();
    let run = eval_args(&dir.path().join("logged.jsonl"), EPISODES)
        .arg("--logs")
        .arg(mnt.join("logs"))
        .output()
        .unwrap();
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("No space left"));
    drop(disk);
    let (json, whole_json) = (dir.path().join("r.json"), dir.path().join("w.json"));
    ok(&eval_args(&moved, EPISODES)
        .arg("--resume")
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap());
    ok(&eval_args(&dir.path().join("w.jsonl"), EPISODES)
        .arg("--json")
        .arg(&whole_json)
        .output()
        .unwrap());
    assert_eq!(summary(&json), summary(&whole_json));
}
