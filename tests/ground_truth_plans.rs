//! The plan converter against ALFRED's reference: every one of the 820 valid_seen records of
//! `valid_seen_gt_plans.json` (grouping, steps and string) is reproduced exactly.

use std::collections::HashMap;

use envs::alfred::{ground_truth_plan, plans_match, Constants, PlanStep, StepAction};
use integration_tests::valid_seen;
use serde::Deserialize;

#[derive(Deserialize)]
struct Reference {
    task: String,
    repeat_idx: usize,
    gt_plan_grouped: Vec<Vec<Vec<String>>>,
    gt_plan_str: String,
}

fn step(v: &[String]) -> PlanStep {
    PlanStep {
        action: StepAction::parse(&v[0]).unwrap_or_else(|| panic!("unknown action {v:?}")),
        object: v[1].clone(),
        receptacle: v.get(2).cloned(),
    }
}

#[test]
fn converter_reproduces_valid_seen_gt_plans_exactly() {
    let dir = agent::data::default_dir();
    let constants = Constants::load(&dir.join("constants.json")).unwrap();
    let text = std::fs::read_to_string(dir.join("valid_seen_gt_plans.json")).unwrap();
    let references: Vec<Reference> = serde_json::from_str(&text).unwrap();
    assert_eq!(references.len(), 820);
    let trajectories: HashMap<String, _> = valid_seen()
        .into_iter()
        .map(|t| (t.task.clone(), t))
        .collect();
    let mut steps = 0;
    for r in &references {
        let t = &trajectories[&r.task];
        assert!(r.repeat_idx < t.turk_annotations.anns.len());
        let plan = ground_truth_plan(t, &constants).unwrap();
        let expected: Vec<Vec<PlanStep>> = r
            .gt_plan_grouped
            .iter()
            .map(|g| g.iter().map(|s| step(s)).collect())
            .collect();
        assert_eq!(plan.grouped, expected, "{}", r.task);
        assert_eq!(plan.to_plan_string(), r.gt_plan_str, "{}", r.task);
        assert!(plans_match(&plan.to_plan_string(), &r.gt_plan_str));
        steps += plan.steps().count();
    }
    // docs/alfred.md §13: 8,077 ground-truth steps over the 820 episodes.
    assert_eq!(steps, 8077);
}

/// The reference plans come from the expert's low-level actions, `pddl_params` from the
/// generator's task: every one of the 251 trajectories' plans must name its task's parameters,
/// or the metric would blame planners for the data.
#[test]
fn every_valid_seen_reference_plan_names_its_tasks_parameters() {
    let dir = agent::data::default_dir();
    let constants = Constants::load(&dir.join("constants.json")).unwrap();
    let mut checked = 0;
    let mut misses = Vec::new();
    for t in valid_seen() {
        let params = t.pddl_params.as_ref().unwrap();
        let task_type = t.task_type.as_deref().unwrap();
        let plan = ground_truth_plan(&t, &constants).unwrap().to_plan_string();
        let named = envs::alfred::parameters_named(&plan, task_type, params);
        if !named.all() {
            misses.push(format!("{}: {plan} misses {named:?} of {params:?}", t.task));
        }
        // Reading the same task backwards (pick up at the destination, put where it came from)
        // must not pass: swap the last put's receptacle for another one.
        if !params.parent_target.is_empty() {
            let last = plan.rfind("PutObject").unwrap();
            let (head, tail) = plan.split_at(last);
            let words: Vec<&str> = tail.split_whitespace().collect();
            let other = if params.parent_target == "CounterTop" {
                "shelf"
            } else {
                "countertop"
            };
            let swapped = format!("{head}PutObject {} {other}", words[1]);
            assert!(!envs::alfred::parameters_named(&swapped, task_type, params).destination);
        }
        checked += 1;
    }
    // One expert took a cup that already held the spoon, so its plan never names the spoon.
    assert_eq!(misses.len(), 1, "{}", misses.join("\n"));
    assert!(misses[0].starts_with("pick_and_place_with_movable_recep-Spoon-Cup-SinkBasin-6/"));
    assert_eq!(checked, 251);
}
