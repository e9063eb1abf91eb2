//! Training pairs from ALFRED's expert data: the simulator's ground truth stands in for the
//! paper's MiniGPT-v2 captions.
//!
//! - `describe_frame`: the "I saw" text of a frame — the visible objects, largest first, with a
//!   coarse direction and distance.
//! - `frame_pair`: frame tokens → that description (the egocentric query).
//! - `planning_pairs`: static planning, as HLP scores it — from the initial frame's description,
//!   the goal instruction and the completed ground-truth steps, the next step (or `Stop`).

use std::collections::BTreeMap;

use envs::alfred::Plan;
use envs::Observation;
use serde::{Deserialize, Serialize};

use crate::prompt;
use crate::semantic::class_phrase;

/// Objects with fewer pixels than this are not mentioned.
const MIN_PIXELS: usize = 150;
/// At most this many objects are mentioned.
const MAX_OBJECTS: usize = 8;

/// "a fridge on the left, near; a mug ahead, far; …" from the instance mask and depth.
pub fn describe_frame(obs: &Observation) -> String {
    let f = &obs.frame;
    // Per object instance: pixel count, column sum, depth sum.
    let mut stats: BTreeMap<u32, (usize, f64, f64)> = BTreeMap::new();
    for (i, (&inst, &d)) in f.instance.iter().zip(&f.depth_m).enumerate() {
        let is_object = obs
            .instances
            .get(inst as usize)
            .is_some_and(|x| x.object.is_some());
        if !is_object || !d.is_finite() {
            continue;
        }
        let e = stats.entry(inst).or_default();
        e.0 += 1;
        e.1 += (i % f.width) as f64;
        e.2 += f64::from(d);
    }
    let mut seen: Vec<(u32, usize, f64, f64)> = stats
        .into_iter()
        .filter(|(_, s)| s.0 >= MIN_PIXELS)
        .map(|(k, (n, col, depth))| (k, n, col / n as f64, depth / n as f64))
        .collect();
    seen.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let phrases: Vec<String> = seen
        .iter()
        .take(MAX_OBJECTS)
        .map(|&(k, _, col, depth)| {
            let class = &obs.instances[k as usize].class;
            let third = f.width as f64 / 3.0;
            let side = if col < third {
                "on the left"
            } else if col > 2.0 * third {
                "on the right"
            } else {
                "ahead"
            };
            let range = if depth < 1.5 { "near" } else { "far" };
            format!("a {} {side}, {range}", class_phrase(class))
        })
        .collect();
    if phrases.is_empty() {
        "nothing close".to_string()
    } else {
        phrases.join("; ")
    }
}

/// The task type of frame–language pairs.
pub const FRAME_PAIR: &str = "frame";

/// One training example: the prompt after the 3D tokens, the answer, and which cached feature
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
    pub features: Option<usize>,
}

/// A frame–language pair: frame tokens, then " I saw" → the frame's description.
pub fn frame_pair(task: &str, features: usize, description: &str) -> PlanningPair {
    PlanningPair {
        task: task.to_string(),
        repeat_idx: 0,
        task_type: FRAME_PAIR.to_string(),
        prompt: prompt::frame_query().after,
        answer: description.to_string(),
        features: Some(features),
    }
}

/// The static-planning pairs of one episode: for k = 0..=n, the first k ground-truth steps done,
/// the (k+1)-th step to produce; the last answer is `Stop`.
pub fn planning_pairs(
    task: &str,
    repeat_idx: usize,
    task_type: &str,
    goal: &str,
    frame_description: &str,
    plan: &Plan,
    features: Option<usize>,
) -> Vec<PlanningPair> {
    let steps: Vec<String> = plan.steps().map(|s| s.to_string()).collect();
    (0..=steps.len())
        .map(|k| PlanningPair {
            task: task.to_string(),
            repeat_idx,
            task_type: task_type.to_string(),
            prompt: prompt::planning_query(frame_description, goal, &steps[..k]).after,
            answer: steps.get(k).cloned().unwrap_or_else(|| "Stop".to_string()),
            features,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use envs::alfred::PlanStep;

    #[test]
    fn pairs_walk_the_plan_and_end_with_stop() {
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
        let pairs = planning_pairs(
            "t/trial",
            1,
            "pick_and_place_simple",
            "Put a mug in the sink.",
            "a mug ahead, near",
            &plan,
            Some(7),
        );
        assert_eq!(pairs.len(), 4);
        assert_eq!(pairs[0].answer, "Navigation countertop");
        assert!(pairs[0].prompt.contains("Completed steps: none."));
        assert_eq!(pairs[2].answer, "PutObject mug sink");
        assert!(pairs[2]
            .prompt
            .contains("Completed steps: Navigation countertop, PickupObject mug."));
        assert_eq!(pairs[3].answer, "Stop");
        assert!(pairs.iter().all(|p| p.features == Some(7)));
    }
}
