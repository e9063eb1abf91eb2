//! The measures of a plan, defined once for every report: how one episode's plan is judged
//! against the ground truth (exactly, as a prefix, by the task parameters it names), and the
//! shares and per-task-type groups that `eval`, `merge` and `plan` compute from the episodes.
//! SR, GC and the path-weighted rates are `envs::alfred::Metrics`.

use std::collections::BTreeMap;

use envs::alfred::trajectory::PddlParams;
use envs::alfred::{parameters_named, plan_is_prefix, plans_match, Trajectory};
use serde::{Deserialize, Serialize};

/// One episode's plan against the ground truth (docs/alfred.md §12).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PlanJudgement {
    /// HLP: the plan is exactly the ground truth.
    pub exact: bool,
    /// The plan is the ground truth or a prefix of it (dynamic HLP's upper end).
    pub prefix: bool,
    /// The plan names the task's object, destination, movable receptacle and lamp.
    pub parameters: bool,
}

impl PlanJudgement {
    /// `plan` (steps joined by ", ") against `truth`, with the parameters read from `pursued`:
    /// the plan and the step that failed, for an episode that stopped on one; the plan itself
    /// for a static plan.
    pub fn of(plan: &str, pursued: &str, truth: &str, t: &Trajectory) -> PlanJudgement {
        let task_type = t.task_type.as_deref().unwrap_or_default();
        PlanJudgement::against(plan, pursued, truth, task_type, t.pddl_params.as_ref())
    }

    /// [`PlanJudgement::of`] with the task's type and parameters (none: no parameter named).
    pub fn against(
        plan: &str,
        pursued: &str,
        truth: &str,
        task_type: &str,
        params: Option<&PddlParams>,
    ) -> PlanJudgement {
        PlanJudgement {
            exact: plans_match(plan, truth),
            prefix: plan_is_prefix(plan, truth),
            parameters: params.is_some_and(|p| parameters_named(pursued, task_type, p).all()),
        }
    }
}

/// The plan measures over a set of episodes (`plan`'s report; `eval`'s summary holds the
/// same two beside the prefix share).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct PlanScores {
    pub episodes: usize,
    /// The whole plan is exactly the ground truth.
    pub hlp_accuracy: f64,
    /// The plan names the task's object, destination, movable receptacle and lamp.
    pub parameters_accuracy: f64,
}

impl PlanScores {
    pub fn of<T>(items: &[T], judged: impl Fn(&T) -> PlanJudgement) -> PlanScores {
        PlanScores {
            episodes: items.len(),
            hlp_accuracy: share(items, |i| judged(i).exact),
            parameters_accuracy: share(items, |i| judged(i).parameters),
        }
    }
}

/// The share of `items` for which `hit` holds (0 of none).
pub fn share<T>(items: &[T], hit: impl Fn(&T) -> bool) -> f64 {
    items.iter().filter(|i| hit(i)).count() as f64 / items.len().max(1) as f64
}

/// `items` grouped by task type (in name order), each group summarised.
pub fn by_task_type<'a, T, S>(
    items: &'a [T],
    task_type: impl Fn(&T) -> &str,
    summarise: impl Fn(&[&'a T]) -> S,
) -> BTreeMap<String, S> {
    let mut groups: BTreeMap<String, Vec<&'a T>> = BTreeMap::new();
    for item in items {
        groups
            .entry(task_type(item).to_string())
            .or_default()
            .push(item);
    }
    groups
        .into_iter()
        .map(|(k, v)| (k, summarise(&v)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_and_groups_count_what_they_are_given() {
        let items = [
            ("pick", true),
            ("heat", false),
            ("pick", false),
            ("pick", true),
        ];
        assert_eq!(share(&items, |i| i.1), 0.5);
        assert_eq!(share::<u8>(&[], |_| true), 0.0);
        let by = by_task_type(&items, |i| i.0, |g| (g.len(), share(g, |i| i.1)));
        assert_eq!(by.keys().collect::<Vec<_>>(), ["heat", "pick"]);
        assert_eq!(by["pick"], (3, 2.0 / 3.0));
        assert_eq!(by["heat"], (1, 0.0));
    }

    #[test]
    fn a_plan_is_judged_exactly_as_a_prefix_and_by_its_parameters() {
        let params = PddlParams::new("Mug", "Shelf", "", "", false);
        let judge = |plan: &str, pursued: &str, truth: &str| {
            PlanJudgement::against(plan, pursued, truth, "pick_and_place_simple", Some(&params))
        };
        let truth = "Navigation desk, PickupObject mug, Navigation shelf, PutObject mug shelf";
        let half = "Navigation desk, PickupObject mug";
        let j = judge(truth, truth, truth);
        assert_eq!((j.exact, j.prefix, j.parameters), (true, true, true));
        // Stopped halfway: a prefix, and the parameters it pursued are still to be named.
        let j = judge(half, half, truth);
        assert_eq!((j.exact, j.prefix, j.parameters), (false, true, false));
        let j = judge(half, &format!("{half}, PutObject mug shelf"), truth);
        assert_eq!((j.exact, j.prefix, j.parameters), (false, true, true));
        let wrong = "Navigation desk, PickupObject cup";
        let j = judge(wrong, wrong, truth);
        assert_eq!((j.exact, j.prefix, j.parameters), (false, false, false));
        assert_eq!(
            PlanScores::of(&[true, false], |&e| PlanJudgement {
                exact: e,
                prefix: e,
                parameters: true
            }),
            PlanScores {
                episodes: 2,
                hlp_accuracy: 0.5,
                parameters_accuracy: 1.0
            }
        );
    }
}
