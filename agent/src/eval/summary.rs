//! The summary of a run's results (SR, GC, PLW-SR, PLW-GC, dynamic HLP), overall and per task
//! type, and its printing.

use std::collections::BTreeMap;

use envs::alfred::Metrics;
use serde::{Deserialize, Serialize};

use crate::episode::EpisodeResult;
use crate::metrics::{self, PlanScores};

/// The summary `scene-llm eval --json` and `merge --json` write (the shape `plan --json`
/// shares: ARCHITECTURE.md's "Summaries").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// `eval` (dynamic scores; `merge` writes the same); empty inside `by_task_type`.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub command: String,
    /// `scene-llm` or `oracle`; empty inside `by_task_type`.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub planner: String,
    /// The model's checkpoint folder, canonical.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<String>,
    pub episodes: usize,
    pub success_rate: f64,
    pub goal_condition_rate: f64,
    pub plw_success_rate: f64,
    pub plw_goal_condition_rate: f64,
    /// Dynamic HLP, low end: the executed plan is exactly the ground truth.
    pub hlp_accuracy: f64,
    /// Dynamic HLP, high end: the completed steps are the ground truth or a prefix of it.
    #[serde(default)]
    pub hlp_prefix_accuracy: f64,
    /// The pursued plan names the task's parameters (object, destination, movable, lamp).
    #[serde(default)]
    pub parameters_accuracy: f64,
    /// Episodes that ended in an error of the run (counted as failures above; `--resume`
    /// runs them again).
    #[serde(default)]
    pub errors: usize,
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub by_task_type: BTreeMap<String, Summary>,
    /// `merge --force`: what the merged files left out of the run or held twice, so a
    /// summary of fewer episodes says so.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub merge_problems: Vec<String>,
}

impl Summary {
    pub fn of(results: &[EpisodeResult]) -> Summary {
        let all: Vec<&EpisodeResult> = results.iter().collect();
        let mut s = Summary::flat(&all);
        s.by_task_type = metrics::by_task_type(results, |r| &r.task_type, Summary::flat);
        s
    }

    fn flat(results: &[&EpisodeResult]) -> Summary {
        let scores: Vec<_> = results.iter().map(|r| r.score()).collect();
        let m = Metrics::of(&scores);
        let plans = PlanScores::of(results, |r| r.judged());
        Summary {
            command: String::new(),
            planner: String::new(),
            checkpoint: None,
            episodes: m.episodes,
            success_rate: m.success_rate,
            goal_condition_rate: m.goal_condition_rate,
            plw_success_rate: m.plw_success_rate,
            plw_goal_condition_rate: m.plw_goal_condition_rate,
            hlp_accuracy: plans.hlp_accuracy,
            hlp_prefix_accuracy: metrics::share(results, |r| r.plan_prefix_match),
            parameters_accuracy: plans.parameters_accuracy,
            errors: results.iter().filter(|r| r.is_error()).count(),
            by_task_type: BTreeMap::new(),
            merge_problems: Vec::new(),
        }
    }

    pub fn print(&self) {
        let row = |name: &str, s: &Summary| {
            println!(
                "{name:<36} {:>5}  SR {:6.2}  GC {:6.2}  PLW-SR {:6.2}  PLW-GC {:6.2}  \
                 HLP {:6.2}–{:6.2}  params {:6.2}",
                s.episodes,
                100.0 * s.success_rate,
                100.0 * s.goal_condition_rate,
                100.0 * s.plw_success_rate,
                100.0 * s.plw_goal_condition_rate,
                100.0 * s.hlp_accuracy,
                100.0 * s.hlp_prefix_accuracy,
                100.0 * s.parameters_accuracy
            )
        };
        row("all", self);
        if self.errors > 0 {
            println!(
                "{} episodes ended in an error of the run (counted as failures; --resume runs \
                 them again)",
                self.errors
            );
        }
        for (k, s) in &self.by_task_type {
            row(&format!("  {k}"), s);
        }
    }
}
