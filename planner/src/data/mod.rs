//! Training pairs from ALFRED's expert data: the simulator's ground truth stands in for the
//! paper's MiniGPT-v2 captions.
//!
//! - `frame_pair`: frame tokens → the frame's "I saw" ([`crate::saw`]), the egocentric query.
//! - `plan_sequence`: static planning, as HLP scores it — from the initial frame's description
//!   and the goal instruction, each next ground-truth step after the completed ones, then `Stop`.
//!
//! The modules prepare a training run's data from a records file: [`inputs`] (each
//! trajectory's start looked around), [`cache`] (pairs and feature blocks kept in the run's
//! folder under a key of what made them), [`replayed`] (the loop's queries and more frames
//! from replaying the expert), [`goals`] (goal-token blocks and the goal parser's sentence) and
//! [`batch`] (the mixture a batch draws from). [`training_set`] puts them together.

pub mod batch;
pub mod cache;
pub mod goals;
pub mod inputs;
pub mod replayed;

use std::path::Path;

use envs::alfred::{ground_truth_plan, Constants, Plan};
use envs::Simulator;
use serde::{Deserialize, Serialize};

use crate::error::{PlannerError, Result};
use crate::prompt::{self, StepWords};
use crate::saw::SawFormat;
use crate::tokens::TokenRecipe;
pub use replayed::LOOP_PAIR;

/// The task type of frame–language pairs.
pub const FRAME_PAIR: &str = "frame";

/// One training example: the prompt after the 3D tokens, the answer, then further
/// (prompt, answer) segments of the same sequence (a whole plan), and which cached feature
/// block (scene or frame tokens) goes before the prompt.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PlanningPair {
    pub task: String,
    pub repeat_idx: usize,
    /// ALFRED's task type, or [`FRAME_PAIR`].
    pub task_type: String,
    pub prompt: String,
    pub answer: String,
    #[serde(default)]
    pub follow: Vec<(String, String)>,
    #[serde(default)]
    pub features: Option<usize>,
    /// The goal-token block this sequence reads (its prompt then holds no `Task:` words).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal: Option<usize>,
}

/// A frame–language pair: frame tokens, then " I saw" → the frame's description.
pub fn frame_pair(task: &str, features: usize, description: &str) -> PlanningPair {
    PlanningPair {
        task: task.to_string(),
        repeat_idx: 0,
        task_type: FRAME_PAIR.to_string(),
        prompt: prompt::frame_query().after,
        answer: description.to_string(),
        follow: Vec::new(),
        features: Some(features),
        goal: None,
    }
}

/// Static planning of one episode as one teacher-forced sequence: the planning query with no
/// step done → the first ground-truth step, then ` Next-step:` → each further step, and
/// finally `Stop`. Every answer (with its closing `.`) is supervised, so the sequence trains
/// the same predictions as one query per step (see [`prompt::planning_query`]).
pub fn plan_sequence(
    task: &str,
    repeat_idx: usize,
    task_type: &str,
    goal: &str,
    frame_description: &str,
    plan: &Plan,
    words: &StepWords,
) -> PlanningPair {
    let mut answers = plan
        .steps()
        .map(|s| words.speak(&s.to_string()))
        .chain(std::iter::once("Stop".to_string()))
        .map(|s| format!("{s}{}", prompt::STEP_END));
    let first = answers.next().unwrap_or_default();
    PlanningPair {
        task: task.to_string(),
        repeat_idx,
        task_type: task_type.to_string(),
        prompt: prompt::planning_query(frame_description, goal, &[]).after,
        answer: first,
        follow: answers
            .map(|a| (prompt::NEXT_STEP.to_string(), a))
            .collect(),
        features: None,
        goal: None,
    }
}

/// Where a training run's data comes from, and the folder that caches what is made of it.
#[derive(Clone, Copy)]
pub struct Source<'a> {
    /// The records file (or folder) of train trajectories.
    pub data: &'a Path,
    /// Only its first N trajectories.
    pub limit: Option<usize>,
    /// Then N of them stratified by task type, drawn by the seed ([`envs::alfred::sample`]).
    pub sample: Option<(usize, u64)>,
    pub tokens: TokenRecipe,
    pub saw: SawFormat,
    /// The run's folder: the caches go here.
    pub out: &'a Path,
}

impl Source<'_> {
    /// The key of every cache made from this source ([`cache::cache_key`]).
    pub fn cache_key(&self) -> Result<serde_json::Value> {
        cache::cache_key(self.data, self.limit, self.sample, self.tokens, self.saw)
    }
}

/// What a run adds to the expert's plan sequences and two frames per trajectory.
#[derive(Clone, Copy, Default)]
pub struct Extras {
    /// The loop's own queries per trajectory (0: none).
    pub loop_steps: usize,
    /// More frame–language pairs per trajectory (0: none).
    pub frame_steps: usize,
    /// Read the goal as goal tokens: move it out of the prompts into blocks.
    pub goal_tokens: bool,
    /// Also write the goal parser's sentence into the prompts (needs `goal_tokens`).
    pub goal_parse: bool,
}

/// A training run's pairs, the feature blocks they point at, and the goal-token blocks.
pub struct TrainingSet {
    pub pairs: Vec<PlanningPair>,
    pub features: Vec<Vec<f32>>,
    pub goals: Vec<Vec<f32>>,
}

/// The pairs of a run: the plan sequences and frame pairs (from `out`'s cache when it was made
/// from `source`), the extras asked for, the goals as blocks. `resumed` and `init` say whose
/// goal parser writes the goal sentences ([`goals::add_goal_lines`]).
pub fn training_set(
    source: &Source<'_>,
    sim: &Simulator,
    constants: &Constants,
    extras: Extras,
    resumed: bool,
    init: Option<&Path>,
) -> Result<TrainingSet> {
    if extras.goal_parse && !extras.goal_tokens {
        return Err(PlannerError::Invalid(
            "--goal-parse reads the goal tokens' states: pass --goal-tokens too".into(),
        ));
    }
    let (mut pairs, mut features) = expert_pairs(source, sim, constants)?;
    let loops = (extras.loop_steps > 0)
        .then(|| replayed::loop_pairs(source, sim, constants, extras.loop_steps));
    let frames = (extras.frame_steps > 0)
        .then(|| replayed::more_frame_pairs(source, sim, extras.frame_steps));
    for more in [loops, frames].into_iter().flatten() {
        let (mut extra, blocks) = more?;
        for p in &mut extra {
            p.features = p.features.map(|i| i + features.len());
        }
        features.extend(blocks);
        pairs.extend(extra);
    }
    if let Some(bad) = pairs
        .iter()
        .filter_map(|p| p.features)
        .find(|&i| i >= features.len())
    {
        return Err(PlannerError::Invalid(format!(
            "{} points at feature block {bad}, but {} holds {}",
            expert_pairs_path(source).display(),
            source.out.join(FEATURES_FILE).display(),
            features.len()
        )));
    }
    let goals = if extras.goal_tokens {
        let (blocks, targets) = goals::goal_blocks(&mut pairs, source.data, source.out)?;
        if extras.goal_parse {
            goals::add_goal_lines(&mut pairs, &blocks, &targets, source.out, resumed, init)?;
        }
        blocks
    } else {
        Vec::new()
    };
    Ok(TrainingSet {
        pairs,
        features,
        goals,
    })
}

/// The feature blocks of the expert pairs, in the run's folder.
const FEATURES_FILE: &str = "features.safetensors";

/// The expert pairs' cache; it depends on the "I saw" format (the plain ones keep their old
/// name).
fn expert_pairs_path(source: &Source<'_>) -> std::path::PathBuf {
    source.out.join(match source.saw {
        SawFormat::Plain => "pairs.jsonl".to_string(),
        other => format!("pairs-{}.jsonl", other.name()),
    })
}

/// The plan sequences and frame pairs of every trajectory, with their feature blocks: from the
/// cache when it was made from `source`, else looked around and cached.
fn expert_pairs(
    source: &Source<'_>,
    sim: &Simulator,
    constants: &Constants,
) -> Result<cache::Pairs> {
    let (pairs_path, features_path) = (expert_pairs_path(source), source.out.join(FEATURES_FILE));
    let dim = crate::tokens::bundled(source.tokens)?.feature_dim();
    let key = source.cache_key()?;
    if let Some(cached) = cache::read_cached(&pairs_path, &features_path, &key, dim)? {
        return Ok(cached);
    }
    let inputs = inputs::episode_inputs(
        source.data,
        sim,
        constants,
        source.limit,
        source.sample,
        source.tokens,
        source.saw,
    )?;
    let words = crate::step_classes::step_words(constants);
    let (pairs, features) = pairs_of(&inputs, constants, &words)?;
    cache::write_cached(&pairs_path, &features_path, &key, &pairs, &features, dim)?;
    Ok((pairs, features))
}

/// Plan sequences and frame pairs, and the feature blocks they point at (scene tokens of
/// trajectory i at 3i, its two frames at 3i + 1 and 3i + 2).
pub fn pairs_of(
    inputs: &[inputs::EpisodeInput],
    constants: &Constants,
    words: &StepWords,
) -> Result<cache::Pairs> {
    let mut pairs = Vec::new();
    let mut features = Vec::with_capacity(inputs.len() * 3);
    for (i, input) in inputs.iter().enumerate() {
        let t = &input.trajectory;
        let plan = ground_truth_plan(t, constants)?;
        features.push(input.scene.clone());
        let task_type = t.task_type.clone().unwrap_or_default();
        for (k, ann) in t.turk_annotations.anns.iter().enumerate() {
            let mut sequence = plan_sequence(
                &t.task,
                k,
                &task_type,
                &ann.task_desc,
                &input.description,
                &plan,
                words,
            );
            sequence.features = Some(3 * i);
            pairs.push(sequence);
        }
        for (j, (f, description)) in input.frames.iter().enumerate() {
            features.push(f.clone());
            pairs.push(frame_pair(&t.task, 3 * i + 1 + j, description));
        }
    }
    Ok((pairs, features))
}

#[cfg(test)]
mod tests {
    use super::*;
    use envs::alfred::{PlanStep, StepAction};

    #[test]
    fn a_plan_sequence_walks_the_plan_and_ends_with_stop() {
        let step =
            |a: &str, o: &str, r: Option<&str>| PlanStep::new(StepAction::parse(a).unwrap(), o, r);
        let plan = Plan {
            grouped: vec![
                vec![step("Navigation", "CounterTop", None)],
                vec![step("PickupObject", "Mug", None)],
                vec![step("PutObject", "Mug", Some("Sink"))],
            ],
        };
        let words = StepWords::new(["CounterTop", "Mug", "Sink"]);
        let p = plan_sequence(
            "t/trial",
            1,
            "pick_and_place_simple",
            "Put a mug in the sink.",
            "a mug ahead, near",
            &plan,
            &words,
        );
        assert_eq!(
            p.prompt,
            " I saw a mug ahead, near. Task: Put a mug in the sink. Next-step:"
        );
        assert_eq!(p.answer, "Navigation counter top.");
        let next = |a: &str| (" Next-step:".to_string(), a.to_string());
        assert_eq!(
            p.follow,
            [
                next("PickupObject mug."),
                next("PutObject mug sink."),
                next("Stop.")
            ]
        );
        // The text up to each answer is that step's planning query.
        let mut text = p.prompt.clone();
        let done = [
            "Navigation counter top",
            "PickupObject mug",
            "PutObject mug sink",
        ]
        .map(String::from);
        for (k, (q, a)) in std::iter::once(&(String::new(), p.answer.clone()))
            .chain(&p.follow)
            .enumerate()
        {
            text.push_str(q);
            let query =
                prompt::planning_query("a mug ahead, near", "Put a mug in the sink.", &done[..k]);
            assert_eq!(text, query.after, "step {k}");
            text.push(' ');
            text.push_str(a);
        }
    }

    /// Two bundled trajectories looked around and made into pairs: every annotation a plan
    /// sequence reading the trajectory's scene block (3i) that walks its ground-truth plan to
    /// Stop, and two frame pairs pointing at blocks 3i + 1 and 3i + 2.
    #[test]
    fn expert_pairs_point_at_their_feature_blocks() {
        let dir = envs::alfred::default_data_dir();
        let layouts =
            std::sync::Arc::new(envs::alfred::Layouts::load(&dir.join("layouts.json.gz")).unwrap());
        let constants = std::sync::Arc::new(Constants::load(&dir.join("constants.json")).unwrap());
        let mut records = envs::alfred::read_records(&dir.join("valid_seen.jsonl.gz")).unwrap();
        records.truncate(2);
        let sim = Simulator::new(layouts, constants.clone());
        let inputs = inputs::inputs_of(
            &records,
            &sim,
            &constants,
            TokenRecipe::PAPER,
            SawFormat::Grounded,
        )
        .unwrap();
        let words = crate::step_classes::step_words(&constants);
        let (pairs, features) = pairs_of(&inputs, &constants, &words).unwrap();
        assert_eq!(features.len(), 6);
        let dim = crate::tokens::bundled(TokenRecipe::PAPER)
            .unwrap()
            .feature_dim();
        assert!(features.iter().all(|f| !f.is_empty() && f.len() % dim == 0));
        for (i, input) in inputs.iter().enumerate() {
            let t = &input.trajectory;
            let mine: Vec<&PlanningPair> = pairs.iter().filter(|p| p.task == t.task).collect();
            let (frames, plans): (Vec<&PlanningPair>, Vec<&PlanningPair>) =
                mine.iter().partition(|p| p.task_type == FRAME_PAIR);
            assert_eq!(plans.len(), t.turk_annotations.anns.len());
            let truth = ground_truth_plan(t, &constants).unwrap();
            let spoken: Vec<String> = truth
                .steps()
                .map(|s| format!("{}.", words.speak(&s.to_string())))
                .chain(["Stop.".to_string()])
                .collect();
            for p in &plans {
                assert_eq!(p.features, Some(3 * i));
                let answers: Vec<&str> = std::iter::once(p.answer.as_str())
                    .chain(p.follow.iter().map(|(_, a)| a.as_str()))
                    .collect();
                assert_eq!(answers, spoken, "{}", t.task);
            }
            let blocks: Vec<Option<usize>> = frames.iter().map(|p| p.features).collect();
            assert_eq!(blocks, [Some(3 * i + 1), Some(3 * i + 2)]);
            // The first frame pair's text is the start's "I saw", which the plans read.
            assert_eq!(frames[0].answer, input.description);
            assert!(plans[0].prompt.contains(&input.description));
        }
    }
}
