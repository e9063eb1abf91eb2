//! What an episode leaves: its steps as the log records them, ALFRED's per-episode results, and
//! why it ended.

use envs::alfred::{
    ground_truth_plan, Budget, Constants, Episode, EpisodeScore, Goal, GoalProgress, Plan, PlanStep,
};
use serde::{Deserialize, Serialize};

use crate::controller::{LowLevelRecord, StepFailure};
use crate::metrics::PlanJudgement;

/// One high-level step as the log records it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HighLevelRecord {
    pub step: String,
    /// "I saw" text the planning query read.
    pub saw: String,
    /// `None` when the step completed.
    pub failure: Option<String>,
    /// Low-level actions it took.
    pub actions: Vec<LowLevelRecord>,
}

/// ALFRED's per-episode results, and what the agent did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    pub task: String,
    pub repeat_idx: usize,
    pub task_type: String,
    pub goal_instruction: String,
    pub success: bool,
    pub goal_conditions_met: usize,
    pub goal_conditions_total: usize,
    pub path_len_agent: usize,
    pub path_len_expert: usize,
    pub fails: usize,
    pub executed_plan: String,
    pub ground_truth_plan: String,
    /// Dynamic HLP, low end: the executed plan equals the ground truth.
    pub plan_match: bool,
    /// Dynamic HLP, high end: the completed steps are the ground truth or a prefix of it.
    #[serde(default)]
    pub plan_prefix_match: bool,
    /// The plan the agent pursued (its completed steps, and the step it ended on when that
    /// failed) names the task's object, destination, movable receptacle and lamp.
    #[serde(default)]
    pub parameters_match: bool,
    pub ended_because: Ended,
    pub seconds: f64,
}

/// Why an episode ended. Results files and logs hold it as its text (`Display`), which reads
/// back as the same value.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(into = "String", from = "String")]
pub enum Ended {
    /// The planner said Stop (or the oracle's plan ran out).
    Stop,
    /// ALFRED's step or failure budget is spent.
    OutOfBudget,
    /// This many high-level steps were planned.
    StepCap(usize),
    /// One step failed this many times in a row.
    Failed {
        step: String,
        times: usize,
        why: String,
    },
    /// The demo's user stopped it before its end.
    Stopped,
    /// The run could not run the episode (its scene, its simulator): `--resume` runs it again.
    Error(String),
    /// A reason written by another version, kept as it was.
    Other(String),
}

const STOPPED: &str = "stopped by the user";

impl std::fmt::Display for Ended {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Ended::Stop => f.write_str("stop"),
            Ended::OutOfBudget => write!(f, "{}", StepFailure::OutOfBudget),
            Ended::StepCap(n) => write!(f, "{n} high-level steps were planned"),
            Ended::Failed { step, times, why } => write!(f, "{step} failed {times} times: {why}"),
            Ended::Stopped => f.write_str(STOPPED),
            Ended::Error(reason) => write!(f, "error: {reason}"),
            Ended::Other(text) => f.write_str(text),
        }
    }
}

impl From<Ended> for String {
    fn from(e: Ended) -> String {
        e.to_string()
    }
}

impl From<String> for Ended {
    fn from(text: String) -> Ended {
        if text == "stop" {
            return Ended::Stop;
        }
        if text == STOPPED {
            return Ended::Stopped;
        }
        if text == StepFailure::OutOfBudget.to_string() {
            return Ended::OutOfBudget;
        }
        if let Some(reason) = text.strip_prefix("error: ") {
            return Ended::Error(reason.to_string());
        }
        if let Some(n) = text
            .strip_suffix(" high-level steps were planned")
            .and_then(|n| n.parse().ok())
        {
            return Ended::StepCap(n);
        }
        let failed = text.split_once(" failed ").and_then(|(step, rest)| {
            let (times, why) = rest.split_once(" times: ")?;
            Some(Ended::Failed {
                step: step.to_string(),
                times: times.parse().ok()?,
                why: why.to_string(),
            })
        });
        failed.unwrap_or(Ended::Other(text))
    }
}

impl EpisodeResult {
    /// Whether the episode ended in an error of the run (its scene, its simulator), not by
    /// the agent: `--resume` runs it again.
    pub fn is_error(&self) -> bool {
        matches!(self.ended_because, Ended::Error(_))
    }

    /// An episode the backend could not run (a broken scene, a dead server): a failure with
    /// its reason and the goal conditions it would have had, so the metrics still count it.
    pub fn errored(episode: &Episode, constants: &Constants, reason: String) -> EpisodeResult {
        let t = &episode.trajectory;
        let total = Goal::from_trajectory(t).map_or(0, |g| g.total());
        EpisodeResult {
            task: t.task.clone(),
            repeat_idx: episode.repeat_idx,
            task_type: t.task_type.clone().unwrap_or_default(),
            goal_instruction: episode.goal_instruction().to_string(),
            success: false,
            goal_conditions_met: 0,
            goal_conditions_total: total,
            path_len_agent: 0,
            path_len_expert: envs::alfred::expert_actions(t).map_or(0, |a| a.len()),
            fails: 0,
            executed_plan: String::new(),
            ground_truth_plan: ground_truth_plan(t, constants)
                .map(|p| p.to_plan_string())
                .unwrap_or_default(),
            plan_match: false,
            plan_prefix_match: false,
            parameters_match: false,
            ended_because: Ended::Error(reason),
            seconds: 0.0,
        }
    }

    /// The result of an episode the loop ran: `done` the steps completed, `last_failed` the
    /// step it ended on when that failed (goal understanding is judged on what the agent set
    /// out to do, so that step counts even when the controller could not complete it).
    #[allow(clippy::too_many_arguments)]
    pub fn of_run(
        episode: &Episode,
        goal_instruction: String,
        truth: &Plan,
        done: &[PlanStep],
        last_failed: Option<&str>,
        progress: GoalProgress,
        budget: &Budget,
        ended: Ended,
    ) -> anyhow::Result<EpisodeResult> {
        let t = &episode.trajectory;
        let executed = done
            .iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join(", ");
        let truth_string = truth.to_plan_string();
        let pursued = match last_failed {
            Some(step) if executed.is_empty() => step.to_string(),
            Some(step) => format!("{executed}, {step}"),
            None => executed.clone(),
        };
        let task_type = t.task_type.clone().unwrap_or_default();
        let judged = PlanJudgement::of(&executed, &pursued, &truth_string, t);
        Ok(EpisodeResult {
            task: t.task.clone(),
            repeat_idx: episode.repeat_idx,
            task_type,
            goal_instruction,
            success: progress.success(),
            goal_conditions_met: progress.met,
            goal_conditions_total: progress.total,
            path_len_agent: budget.steps,
            path_len_expert: envs::alfred::expert_actions(t)?.len(),
            fails: budget.fails,
            plan_match: judged.exact,
            plan_prefix_match: judged.prefix,
            parameters_match: judged.parameters,
            executed_plan: executed,
            ground_truth_plan: truth_string,
            ended_because: ended,
            seconds: 0.0,
        })
    }

    /// How its executed plan was judged.
    pub fn judged(&self) -> PlanJudgement {
        PlanJudgement {
            exact: self.plan_match,
            prefix: self.plan_prefix_match,
            parameters: self.parameters_match,
        }
    }

    pub fn score(&self) -> EpisodeScore {
        EpisodeScore {
            success: self.success,
            conditions_met: self.goal_conditions_met,
            conditions_total: self.goal_conditions_total,
            steps: self.path_len_agent,
            expert_steps: self.path_len_expert,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn why_an_episode_ended_reads_back_from_its_text() {
        for (ended, text) in [
            (Ended::Stop, "stop"),
            (
                Ended::OutOfBudget,
                "ALFRED's step or failure budget is spent",
            ),
            (Ended::StepCap(40), "40 high-level steps were planned"),
            (
                Ended::Failed {
                    step: "SliceObject apple".into(),
                    times: 3,
                    why: "Apple never came into view".into(),
                },
                "SliceObject apple failed 3 times: Apple never came into view",
            ),
            (
                Ended::Error("scene FloorPlan9: no layout".into()),
                "error: scene FloorPlan9: no layout",
            ),
            (
                Ended::Other("the user stopped it".into()),
                "the user stopped it",
            ),
        ] {
            assert_eq!(ended.to_string(), text);
            assert_eq!(Ended::from(text.to_string()), ended, "{text}");
            let json = serde_json::to_string(&ended).unwrap();
            assert_eq!(json, serde_json::to_string(text).unwrap());
            assert_eq!(serde_json::from_str::<Ended>(&json).unwrap(), ended);
        }
    }
}
