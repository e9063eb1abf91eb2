//! Training pairs from ALFRED's expert data: the simulator's ground truth stands in for the
//! paper's MiniGPT-v2 captions.
//!
//! - `frame_pair`: frame tokens → the frame's "I saw" ([`crate::saw`]), the egocentric query.
//! - `plan_sequence`: static planning, as HLP scores it — from the initial frame's description
//!   and the goal instruction, each next ground-truth step after the completed ones, then `Stop`.

use envs::alfred::Plan;
use serde::{Deserialize, Serialize};

use crate::prompt::{self, StepWords};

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

#[cfg(test)]
mod tests {
    use super::*;
    use envs::alfred::PlanStep;

    #[test]
    fn a_plan_sequence_walks_the_plan_and_ends_with_stop() {
        let step = |a: &str, o: &str, r: Option<&str>| PlanStep {
            action: a.into(),
            object: o.into(),
            receptacle: r.map(str::to_string),
        };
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
}
