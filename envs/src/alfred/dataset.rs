//! Reading trajectories (compact `*.jsonl.gz`, plain `*.jsonl`, or an original
//! `json_2.1.0/<split>/<task>/<trial>/traj_data.json` tree), splits and episodes.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::trajectory::Trajectory;
use crate::action::Action;
use crate::error::{EnvError, Result};
use crate::object::ObjectId;

/// One unparsed trajectory and where it came from (`file:line` or a `traj_data.json` path).
#[derive(Clone, Debug)]
pub struct Record {
    pub path: PathBuf,
    /// `line 12`, or the task name for a `traj_data.json`.
    pub item: String,
    /// `<task folder>/<trial>` and split, when the directory names give them.
    pub task_from_path: Option<(String, String)>,
    pub text: String,
}

impl Record {
    /// `file: line N`, or the traj_data.json path.
    pub fn source(&self) -> String {
        if self.item.starts_with("line ") {
            format!("{}: {}", self.path.display(), self.item)
        } else {
            self.path.display().to_string()
        }
    }

    /// Parse the record; errors name the file and the line.
    pub fn parse(&self) -> Result<Trajectory> {
        let mut trajectory: Trajectory =
            serde_json::from_str(&self.text).map_err(|source| EnvError::Json {
                path: self.path.clone(),
                item: self.item.clone(),
                source,
            })?;
        if let Some((task, split)) = &self.task_from_path {
            if trajectory.task.is_empty() {
                trajectory.task = task.clone();
            }
            if trajectory.split.is_empty() {
                trajectory.split = split.clone();
            }
        }
        if trajectory.task.is_empty() {
            trajectory.task = trajectory.task_id.clone();
        }
        Ok(trajectory)
    }
}

/// Longest trajectory record read (one JSON line): ALFRED's largest are about 200 kB.
pub const MAX_RECORD_BYTES: usize = 16 << 20;

/// Read every trajectory record under `path`: a `.jsonl.gz`/`.jsonl` file, a `traj_data.json`,
/// or a directory searched recursively for `traj_data.json` files (sorted, so runs are stable).
pub fn read_records(path: &Path) -> Result<Vec<Record>> {
    let io = |source| EnvError::Io {
        path: path.to_path_buf(),
        source,
    };
    let meta = std::fs::metadata(path).map_err(io)?;
    if meta.is_dir() {
        let mut files = Vec::new();
        find_traj_files(path, &mut files)?;
        files.sort();
        return files.iter().map(|f| read_traj_data(f)).collect();
    }
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    if name.ends_with(".json") {
        return Ok(vec![read_traj_data(path)?]);
    }
    let file = File::open(path).map_err(io)?;
    let reader: Box<dyn Read> = if name.ends_with(".gz") {
        Box::new(flate2::read::MultiGzDecoder::new(file))
    } else {
        Box::new(file)
    };
    let mut records = Vec::new();
    let mut reader = BufReader::new(reader);
    for i in 0.. {
        let bytes = match crate::files::read_line_bounded(&mut reader, MAX_RECORD_BYTES) {
            Ok(Some(b)) => b,
            Ok(None) => break,
            Err(e) if e.kind() == std::io::ErrorKind::InvalidData => {
                return Err(EnvError::Data {
                    file: path.display().to_string(),
                    item: format!("line {}", i + 1),
                    message: format!(
                        "longer than {MAX_RECORD_BYTES} bytes; not a trajectory record"
                    ),
                })
            }
            Err(e) => return Err(io(e)),
        };
        let line = String::from_utf8(bytes).map_err(|_| EnvError::Data {
            file: path.display().to_string(),
            item: format!("line {}", i + 1),
            message: "not UTF-8".into(),
        })?;
        let line = line.trim_end_matches(['\n', '\r']).to_string();
        if line.trim().is_empty() {
            continue;
        }
        records.push(Record {
            path: path.to_path_buf(),
            item: format!("line {}", i + 1),
            task_from_path: None,
            text: line,
        });
    }
    Ok(records)
}

/// Every `traj_data.json` below `dir`. Symlinked folders are followed once each: a link back
/// up the tree (a loop) is not walked again.
fn find_traj_files(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    find_traj_files_once(dir, out, &mut std::collections::HashSet::new())
}

fn find_traj_files_once(
    dir: &Path,
    out: &mut Vec<PathBuf>,
    seen: &mut std::collections::HashSet<PathBuf>,
) -> Result<()> {
    let io = |source| EnvError::Io {
        path: dir.to_path_buf(),
        source,
    };
    if !seen.insert(std::fs::canonicalize(dir).map_err(io)?) {
        return Ok(());
    }
    let mut entries = std::fs::read_dir(dir)
        .map_err(io)?
        .map(|e| e.map(|e| e.path()))
        .collect::<std::io::Result<Vec<_>>>()
        .map_err(io)?;
    // A stable order whatever the file system returns.
    entries.sort();
    for path in entries {
        if path.is_dir() {
            find_traj_files_once(&path, out, seen)?;
        } else if path.file_name().is_some_and(|n| n == "traj_data.json") {
            out.push(path);
        }
    }
    Ok(())
}

fn read_traj_data(path: &Path) -> Result<Record> {
    let text = std::fs::read_to_string(path).map_err(|source| EnvError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    // <split>/<task folder>/<trial>/traj_data.json
    let names: Vec<String> = path
        .ancestors()
        .skip(1)
        .take(3)
        .filter_map(|p| p.file_name().and_then(|n| n.to_str()).map(str::to_string))
        .collect();
    // train/valid: <split>/<task folder>/<trial>; tests: tests_{seen,unseen}/<trial>.
    let task_from_path = match names.as_slice() {
        [trial, split, ..] if split.starts_with("tests_") => Some((trial.clone(), split.clone())),
        [trial, folder, split] => Some((format!("{folder}/{trial}"), split.clone())),
        _ => None,
    };
    let item = task_from_path
        .as_ref()
        .map_or_else(|| "traj_data.json".to_string(), |(t, _)| t.clone());
    Ok(Record {
        path: path.to_path_buf(),
        item,
        task_from_path,
        text,
    })
}

/// An episode: a trajectory and one of its annotations.
#[derive(Clone, Debug)]
pub struct Episode {
    pub trajectory: Arc<Trajectory>,
    pub repeat_idx: usize,
}

impl Episode {
    /// The goal instruction (`task_desc`) of this annotation.
    pub fn goal_instruction(&self) -> &str {
        self.trajectory
            .turk_annotations
            .anns
            .get(self.repeat_idx)
            .map_or("", |a| a.task_desc.as_str())
    }
}

/// `splits_oct21.json`: `{split: [{task, repeat_idx}]}`.
#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(transparent)]
pub struct Splits(pub BTreeMap<String, Vec<SplitEntry>>);

#[derive(Clone, Debug, PartialEq, Eq, Deserialize, Serialize)]
pub struct SplitEntry {
    pub repeat_idx: usize,
    pub task: String,
}

impl Splits {
    pub fn load(path: &Path) -> Result<Splits> {
        super::read_json(path, "splits")
    }
}

/// The episodes of `trajectories`: the split's list when one is given (it drops two train
/// annotations, docs/alfred.md §1), else one per annotation.
pub fn episodes(trajectories: &[Arc<Trajectory>], split: Option<&[SplitEntry]>) -> Vec<Episode> {
    match split {
        Some(entries) => {
            let by_task: BTreeMap<&str, &Arc<Trajectory>> =
                trajectories.iter().map(|t| (t.task.as_str(), t)).collect();
            entries
                .iter()
                .filter_map(|e| {
                    by_task.get(e.task.as_str()).map(|t| Episode {
                        trajectory: Arc::clone(t),
                        repeat_idx: e.repeat_idx,
                    })
                })
                .collect()
        }
        None => trajectories
            .iter()
            .flat_map(|t| {
                (0..t.turk_annotations.anns.len()).map(|repeat_idx| Episode {
                    trajectory: Arc::clone(t),
                    repeat_idx,
                })
            })
            .collect(),
    }
}

/// The expert's low-level actions as typed actions.
pub fn expert_actions(trajectory: &Trajectory) -> Result<Vec<Action>> {
    let Some(plan) = &trajectory.plan else {
        return Err(EnvError::Data {
            file: trajectory.split.clone(),
            item: trajectory.task.clone(),
            message: "the trajectory has no expert plan (a test trajectory?)".into(),
        });
    };
    plan.low_actions
        .iter()
        .enumerate()
        .map(|(step, low)| {
            let api = &low.api_action;
            let fail = |message: &str| EnvError::ExpertAction {
                task: trajectory.task.clone(),
                step,
                action: api.action.clone(),
                message: message.to_string(),
            };
            let object = || {
                api.object_id
                    .clone()
                    .map(ObjectId)
                    .ok_or_else(|| fail("no objectId"))
            };
            Ok(match api.action.as_str() {
                "MoveAhead" => Action::MoveAhead,
                "RotateLeft" => Action::RotateLeft,
                "RotateRight" => Action::RotateRight,
                "LookUp" => Action::LookUp,
                "LookDown" => Action::LookDown,
                "PickupObject" => Action::Pickup(object()?),
                "PutObject" => Action::Put(
                    api.receptacle_object_id
                        .clone()
                        .map(ObjectId)
                        .ok_or_else(|| fail("no receptacleObjectId"))?,
                ),
                "OpenObject" => Action::Open(object()?),
                "CloseObject" => Action::Close(object()?),
                "ToggleObjectOn" => Action::ToggleOn(object()?),
                "ToggleObjectOff" => Action::ToggleOff(object()?),
                "SliceObject" => Action::Slice(object()?),
                _ => return Err(fail("not one of ALFRED's 12 actions")),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use std::io::Write;

    use super::*;

    fn bundled() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/alfred/valid_seen.jsonl.gz")
    }

    #[test]
    fn compact_file_and_original_tree_read_the_same_trajectory() {
        let records = read_records(&bundled()).unwrap();
        assert_eq!(records.len(), 251);
        let compact = records[0].parse().unwrap();
        // An original traj_data.json has neither `task` nor `split`; the tree names them.
        let mut value: serde_json::Value = serde_json::from_str(&records[0].text).unwrap();
        let object = value.as_object_mut().unwrap();
        object.remove("task");
        object.remove("split");
        let dir = tempfile::tempdir().unwrap();
        let trial = dir.path().join("valid_seen").join(&compact.task);
        std::fs::create_dir_all(&trial).unwrap();
        std::fs::write(trial.join("traj_data.json"), value.to_string()).unwrap();
        let tree = read_records(dir.path()).unwrap();
        assert_eq!(tree.len(), 1);
        assert_eq!(tree[0].parse().unwrap(), compact);
    }

    #[test]
    fn a_test_tree_names_the_bare_trial() {
        let dir = tempfile::tempdir().unwrap();
        let trial = dir
            .path()
            .join("json_2.1.0/tests_seen/trial_T20190907_000000_000000");
        std::fs::create_dir_all(&trial).unwrap();
        std::fs::write(trial.join("traj_data.json"), "{}").unwrap();
        let records = read_records(&dir.path().join("json_2.1.0")).unwrap();
        let (task, split) = records[0].task_from_path.clone().unwrap();
        assert_eq!(task, "trial_T20190907_000000_000000");
        assert_eq!(split, "tests_seen");
    }

    #[test]
    fn an_overlong_line_is_refused_with_its_number() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("big.jsonl");
        let mut text = "{}\n".to_string();
        text.push_str(&"x".repeat(MAX_RECORD_BYTES + 10));
        std::fs::write(&p, text).unwrap();
        let err = read_records(&p).unwrap_err().to_string();
        assert!(err.contains("big.jsonl") && err.contains("line 2"), "{err}");
    }

    #[test]
    fn a_symlink_loop_in_a_data_tree_is_walked_once() {
        let dir = tempfile::tempdir().unwrap();
        let trial = dir
            .path()
            .join("json_2.1.0/tests_seen/trial_T20190907_000000_000000");
        std::fs::create_dir_all(&trial).unwrap();
        std::fs::write(trial.join("traj_data.json"), "{}").unwrap();
        // A link from deep inside back to the top, and a second name for the same trial.
        std::os::unix::fs::symlink(dir.path().join("json_2.1.0"), trial.join("up")).unwrap();
        std::os::unix::fs::symlink(&trial, dir.path().join("json_2.1.0/again")).unwrap();
        let records = read_records(&dir.path().join("json_2.1.0")).unwrap();
        assert_eq!(records.len(), 1);
    }

    #[test]
    fn splits_load_and_name_bad_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("splits.json");
        std::fs::write(
            &path,
            r#"{"valid_seen": [{"repeat_idx": 2, "task": "a/b"}]}"#,
        )
        .unwrap();
        let splits = Splits::load(&path).unwrap();
        assert_eq!(
            splits.0["valid_seen"],
            vec![SplitEntry {
                repeat_idx: 2,
                task: "a/b".into()
            }]
        );
        std::fs::write(&path, r#"{"valid_seen": [{"task": 7}]}"#).unwrap();
        let err = Splits::load(&path).unwrap_err().to_string();
        assert!(err.contains("splits.json"), "{err}");
    }

    #[test]
    fn a_malformed_line_names_its_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.jsonl");
        let good = read_records(&bundled()).unwrap().remove(0).text;
        let mut f = File::create(&path).unwrap();
        writeln!(f, "{good}\n{{\"task\": 3\n{good}").unwrap();
        let records = read_records(&path).unwrap();
        assert_eq!(records.len(), 3);
        assert!(records[0].parse().is_ok() && records[2].parse().is_ok());
        let err = records[1].parse().unwrap_err().to_string();
        assert!(err.contains("bad.jsonl") && err.contains("line 2"), "{err}");
    }

    #[test]
    fn a_missing_file_names_its_path() {
        let err = read_records(Path::new("/nonexistent/valid_seen.jsonl.gz")).unwrap_err();
        assert!(
            err.to_string().contains("/nonexistent/valid_seen.jsonl.gz"),
            "{err}"
        );
    }

    #[test]
    fn expert_actions_convert_and_reject_unknown_ones() {
        let mut t = read_records(&bundled()).unwrap()[0].parse().unwrap();
        let actions = expert_actions(&t).unwrap();
        let plan = t.plan.as_mut().unwrap();
        assert_eq!(actions.len(), plan.low_actions.len());
        assert_eq!(actions[0], Action::LookDown);
        plan.low_actions[3].api_action.action = "Jump".into();
        let err = expert_actions(&t).unwrap_err().to_string();
        assert!(
            err.contains(&t.task) && err.contains("step 3") && err.contains("Jump"),
            "{err}"
        );
    }

    #[test]
    fn episodes_follow_the_split_or_every_annotation() {
        let trajectories: Vec<Arc<Trajectory>> = read_records(&bundled())
            .unwrap()
            .iter()
            .map(|r| Arc::new(r.parse().unwrap()))
            .collect();
        // docs/alfred.md §1: valid_seen has 820 episodes, one per annotation.
        assert_eq!(episodes(&trajectories, None).len(), 820);
        let entries = [SplitEntry {
            repeat_idx: 1,
            task: trajectories[5].task.clone(),
        }];
        let chosen = episodes(&trajectories, Some(&entries));
        assert_eq!(chosen.len(), 1);
        assert_eq!(chosen[0].repeat_idx, 1);
        assert_eq!(
            chosen[0].goal_instruction(),
            trajectories[5].turk_annotations.anns[1].task_desc
        );
    }
}
