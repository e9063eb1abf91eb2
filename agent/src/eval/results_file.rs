//! The results file: a versioned header (the run's identity), then one line per finished
//! episode. Reading it (a line torn by a kill dropped), and readying it for a run or a resume.

use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use super::EvalRun;
use crate::episode::{EpisodeResult, LoopOptions};

/// The first line of a results file: what produced it, its identity. Resuming demands the same
/// identity; merging, the same but for the shard.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub format: String,
    /// The episodes file, its canonical path (format 1: as given).
    pub data: String,
    /// [`envs::files::digest`] of the episodes (absent in format 1).
    #[serde(default)]
    pub data_digest: String,
    /// `oracle` or `scene-llm` (format 1: `scene-llm (checkpoint)`).
    pub planner: String,
    /// The model's checkpoint folder, canonical.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<String>,
    /// The digest of the checkpoint's weights, tokenizer and settings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint_digest: Option<String>,
    pub options: LoopOptions,
    /// The checkpoint whose goal parser decoding kept to (`--goal-parser-from`), canonical.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_parser_from: Option<String>,
    /// `builtin-rays`, `builtin-rendered`, `builtin-geometric` or `thor`; `builtin` in files
    /// written before the visibility rule was recorded (and before the bridge existed).
    #[serde(default = "builtin")]
    pub env: String,
    /// `--shard i/n`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<(usize, usize)>,
    /// `--sample N --seed S`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sample: Option<(usize, u64)>,
    /// `--episodes N` (format 3 on): with the rest, which episodes the run covers, so `merge`
    /// can name those missing. A resumed run may change it (and rewrites the header).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes: Option<usize>,
}

fn builtin() -> String {
    "builtin".into()
}

pub const FORMAT: &str = "scene-llm-eval-3";
/// Results files before their header held `--episodes`: resumed (their header then becomes
/// format 3) and merged, but `merge` cannot tell which of their episodes are missing.
pub const FORMAT_2: &str = "scene-llm-eval-2";
/// Results files before their header held digests: still read and merged, not resumed.
pub const FORMAT_1: &str = "scene-llm-eval-1";

impl Header {
    /// The identity of a run: canonical paths and digests of its episodes and checkpoint.
    pub fn of_run(run: &EvalRun<'_>) -> Result<Header> {
        let canonical = |p: &Path| {
            std::fs::canonicalize(p)
                .map(|c| c.display().to_string())
                .with_context(|| format!("reading {}", p.display()))
        };
        let (checkpoint, checkpoint_digest) = match run.checkpoint {
            Some(dir) => (Some(canonical(dir)?), Some(checkpoint_digest(dir)?)),
            None => (None, None),
        };
        Ok(Header {
            format: FORMAT.into(),
            data: canonical(run.data)?,
            data_digest: envs::files::digest(run.data)
                .with_context(|| format!("reading {}", run.data.display()))?,
            planner: run.planner_name.clone(),
            checkpoint,
            checkpoint_digest,
            options: run.options,
            goal_parser_from: run.goal_parser_from.map(canonical).transpose()?,
            env: run.backend.name().into(),
            shard: run.selection.shard,
            sample: run.selection.sample.map(|n| (n, run.selection.seed)),
            episodes: run.selection.first,
        })
    }

    /// Each setting in which `other` (this run) differs from `self` (`theirs`: "in the file",
    /// "there"), in words.
    pub fn differences(&self, other: &Header, with_shard: bool, theirs: &str) -> Vec<String> {
        let mut out = Vec::new();
        let mut differ = |what: &str, file: String, run: String| {
            if file != run {
                out.push(format!("{what}: {run} here, {file} {theirs}"));
            }
        };
        let on = |b: bool| if b { "on" } else { "off" }.to_string();
        differ("the episodes", self.data.clone(), other.data.clone());
        if self.data == other.data {
            differ(
                "the episodes' content (digest)",
                self.data_digest.clone(),
                other.data_digest.clone(),
            );
        }
        differ("the planner", self.planner.clone(), other.planner.clone());
        let none = || "none".to_string();
        differ(
            "the checkpoint",
            self.checkpoint.clone().unwrap_or_else(none),
            other.checkpoint.clone().unwrap_or_else(none),
        );
        if self.checkpoint == other.checkpoint {
            differ(
                "the checkpoint's weights (digest)",
                self.checkpoint_digest.clone().unwrap_or_else(none),
                other.checkpoint_digest.clone().unwrap_or_else(none),
            );
        }
        differ(
            "the egocentric update (--no-egocentric-update turns it off)",
            on(self.options.egocentric_update),
            on(other.options.egocentric_update),
        );
        differ(
            "the scene update (--no-scene-update turns it off)",
            on(self.options.scene_update),
            on(other.options.scene_update),
        );
        differ(
            "the goal constraint (--no-goal-constraint turns it off)",
            on(self.options.goal_constraint),
            on(other.options.goal_constraint),
        );
        differ(
            "the borrowed goal parser (--goal-parser-from)",
            self.goal_parser_from.clone().unwrap_or_else(none),
            other.goal_parser_from.clone().unwrap_or_else(none),
        );
        let limits = |o: &LoopOptions| {
            format!(
                "{} steps, {} failed actions",
                o.limits.max_steps, o.limits.max_fails
            )
        };
        differ(
            "the episode limits",
            limits(&self.options),
            limits(&other.options),
        );
        differ(
            "the environment (--env, --visibility)",
            self.env.clone(),
            other.env.clone(),
        );
        if with_shard {
            let shard = |s: Option<(usize, usize)>| {
                s.map_or_else(|| "no shard".to_string(), |(i, n)| format!("{i}/{n}"))
            };
            differ("--shard", shard(self.shard), shard(other.shard));
        }
        let sample = |s: Option<(usize, u64)>| {
            s.map_or_else(
                || "no sample".to_string(),
                |(n, seed)| format!("--sample {n} --seed {seed}"),
            )
        };
        differ("the sample", sample(self.sample), sample(other.sample));
        out
    }
}

/// The digest of the files a checkpoint's planner reads (its `.json` and `.safetensors`, its
/// adapter's; a pretrained base is named by SHA-256 in `state.json`).
fn checkpoint_digest(dir: &Path) -> Result<String> {
    let at = planner::checkpoint::files(dir)?;
    let mut files: Vec<std::path::PathBuf> = Vec::new();
    // The adapter folder too: a LoRA checkpoint's trained weights are there.
    for folder in [at.clone(), at.join(planner::checkpoint::ADAPTER)] {
        if !folder.is_dir() {
            continue;
        }
        files.extend(
            std::fs::read_dir(&folder)
                .with_context(|| format!("reading {}", folder.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.is_file()
                        && p.extension()
                            .is_some_and(|x| x == "json" || x == "safetensors")
                }),
        );
    }
    files.sort();
    envs::files::digest_files(&files).with_context(|| format!("reading {}", at.display()))
}

/// A results file: its header and the episodes finished so far.
pub struct Results {
    pub header: Header,
    /// Each episode once: of an episode written twice (an errored one run again by
    /// `--resume`), the last line.
    pub episodes: Vec<EpisodeResult>,
    /// Bytes of the complete lines: a resumed run cuts the file to this length.
    pub complete_len: u64,
    /// Lines that repeated an episode already read (dropped).
    pub duplicates: usize,
}

/// Longest line a results file may hold (an episode result is a few kB).
pub const MAX_LINE_BYTES: usize = 1 << 20;

/// Read a results file. A last line cut short by a kill (no newline) is dropped; any other
/// unreadable line, a line longer than [`MAX_LINE_BYTES`], or a file that is not a results
/// file, is an error.
pub fn read_results(path: &Path) -> Result<Results> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut reader = std::io::BufReader::new(file);
    let mut lines = Vec::new();
    let mut complete_len = 0u64;
    loop {
        let line = match envs::files::read_line_bounded(&mut reader, MAX_LINE_BYTES) {
            Ok(Some(l)) => l,
            Ok(None) => break,
            Err(e) if e.kind() == std::io::ErrorKind::InvalidData => bail!(
                "{}: line {} is longer than {MAX_LINE_BYTES} bytes; not a results file",
                path.display(),
                lines.len() + 1
            ),
            Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
        };
        let n = line.len();
        if line.ends_with(b"\n") {
            complete_len += n as u64;
            let text = String::from_utf8(line).with_context(|| {
                format!("{}: line {} is not UTF-8", path.display(), lines.len() + 1)
            })?;
            lines.push(text);
        }
    }
    let Some(first) = lines.first() else {
        bail!("{}: empty, not a scene-llm results file", path.display());
    };
    let header: Header = serde_json::from_str(first)
        .ok()
        .filter(|h: &Header| [FORMAT, FORMAT_2, FORMAT_1].contains(&h.format.as_str()))
        .with_context(|| {
            format!(
                "{}: line 1 is not a {FORMAT} header; refusing to resume or merge a foreign file",
                path.display()
            )
        })?;
    let episodes = lines[1..]
        .iter()
        .enumerate()
        .map(|(i, l)| {
            serde_json::from_str(l).with_context(|| {
                format!(
                    "{}: line {} is not an episode result",
                    path.display(),
                    i + 2
                )
            })
        })
        .collect::<Result<Vec<EpisodeResult>>>()?;
    let all = episodes.len();
    let mut at: std::collections::HashMap<(String, usize), usize> =
        std::collections::HashMap::new();
    let mut kept: Vec<EpisodeResult> = Vec::new();
    for e in episodes {
        match at.get(&(e.task.clone(), e.repeat_idx)) {
            Some(&i) => kept[i] = e,
            None => {
                at.insert((e.task.clone(), e.repeat_idx), kept.len());
                kept.push(e);
            }
        }
    }
    let episodes = kept;
    Ok(Results {
        header,
        duplicates: all - episodes.len(),
        episodes,
        complete_len,
    })
}

/// Ready `path` for a run with `header` (its writer's lock held): a fresh file gets the header;
/// with `resume`, the file of an earlier run like this one is readied for appends. Returns the
/// episodes the file already holds, without those that ended in an error unless `keep_errors`.
pub(super) fn start_results(
    path: &Path,
    header: &Header,
    resume: bool,
    keep_errors: bool,
) -> Result<Vec<EpisodeResult>> {
    if path.exists() && resume {
        resume_results(path, header, keep_errors)
    } else if path.exists() {
        bail!(
            "{} exists; pass --resume to continue it or choose another --results",
            path.display()
        );
    } else {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        crate::files::write_atomic(path, (serde_json::to_string(header)? + "\n").as_bytes())?;
        Ok(Vec::new())
    }
}

/// Reopen the results file of an earlier run: refused unless its header shows the same run;
/// the header brought up to date, or a line torn by a kill cut off.
fn resume_results(path: &Path, header: &Header, keep_errors: bool) -> Result<Vec<EpisodeResult>> {
    let prior = read_results(path)?;
    if prior.header.format != FORMAT && prior.header.format != FORMAT_2 {
        bail!(
            "{} was written by an older scene-llm ({}), whose header cannot show that the \
             episodes and checkpoint are the same; start a new --results file",
            path.display(),
            prior.header.format
        );
    }
    let differ = prior.header.differences(header, true, "in the file");
    if !differ.is_empty() {
        bail!(
            "{} was written by another run; refusing to resume it. It differs in {}",
            path.display(),
            differ.join("; ")
        );
    }
    let mut finished = prior.episodes;
    if !keep_errors {
        finished.retain(|r| !r.is_error());
    }
    if prior.header.format != header.format || prior.header.episodes != header.episodes {
        rewrite_header(path, header, prior.complete_len)?;
    } else {
        cut_torn_line(path, prior.complete_len)?;
    }
    Ok(finished)
}

/// A new header (format 3, or another --episodes) over the file's first `complete_len` bytes
/// of complete lines, replaced whole: a kill leaves the old file or the new one.
fn rewrite_header(path: &Path, header: &Header, complete_len: u64) -> Result<()> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let body = bytes
        .get(..complete_len as usize)
        .and_then(|b| b.iter().position(|&c| c == b'\n').map(|i| &b[i + 1..]))
        .unwrap_or_default();
    let mut text = (serde_json::to_string(header)? + "\n").into_bytes();
    text.extend_from_slice(body);
    crate::files::write_atomic(path, &text)
}

/// Cut a line left short by a kill, so appends start on a fresh line; the complete lines are
/// never rewritten, so a kill here loses nothing.
fn cut_torn_line(path: &Path, complete_len: u64) -> Result<()> {
    let f = std::fs::OpenOptions::new()
        .write(true)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    if f.metadata()?.len() != complete_len {
        f.set_len(complete_len)
            .and_then(|()| f.sync_all())
            .with_context(|| format!("cutting {}", path.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A results file written before the goal constraint existed was decoded without it: it
    /// reads as off, and a run with it is named another run.
    #[test]
    fn a_header_from_before_the_goal_constraint_reads_as_without_it() {
        let old = r#"{"format":"scene-llm-eval-3","data":"/d/valid_seen.jsonl.gz","data_digest":"9df31f88afc1a7c0","planner":"scene-llm","checkpoint":"/m","checkpoint_digest":"8167e671f4f30149","options":{"egocentric_update":true,"scene_update":true,"limits":{"max_steps":1000,"max_fails":10}},"env":"builtin"}"#;
        let file: Header = serde_json::from_str(old).unwrap();
        assert!(!file.options.goal_constraint);
        let mut now = file.clone();
        now.options = LoopOptions::default();
        assert!(now.options.goal_constraint);
        let said = file.differences(&now, true, "in the file");
        assert_eq!(said.len(), 1, "{said:?}");
        assert!(
            said[0].starts_with(
                "the goal constraint (--no-goal-constraint turns it off): on here, off in the file"
            ),
            "{said:?}"
        );
        now.options.goal_constraint = false;
        assert!(file.differences(&now, true, "in the file").is_empty());
    }

    /// A run that keeps to a borrowed goal parser is another run than one without: a header
    /// from before the option reads as none, and the two are named apart.
    #[test]
    fn a_borrowed_goal_parser_is_part_of_a_runs_identity() {
        let old = r#"{"format":"scene-llm-eval-3","data":"/d/valid_seen.jsonl.gz","data_digest":"9df31f88afc1a7c0","planner":"scene-llm","checkpoint":"/m","checkpoint_digest":"8167e671f4f30149","options":{"egocentric_update":true,"scene_update":true,"goal_constraint":true,"seen_places":true,"limits":{"max_steps":1000,"max_fails":10}},"env":"builtin"}"#;
        let file: Header = serde_json::from_str(old).unwrap();
        assert_eq!(file.goal_parser_from, None);
        let mut now = file.clone();
        now.goal_parser_from = Some("/repo/data/model".into());
        let said = file.differences(&now, true, "in the file");
        assert_eq!(
            said,
            ["the borrowed goal parser (--goal-parser-from): /repo/data/model here, none in the file"]
        );
        let written = serde_json::to_string(&now).unwrap();
        assert!(
            written.contains(r#""goal_parser_from":"/repo/data/model""#),
            "{written}"
        );
        assert!(!serde_json::to_string(&file)
            .unwrap()
            .contains("goal_parser_from"));
    }
}
