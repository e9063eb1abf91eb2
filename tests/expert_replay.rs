//! Replays real ALFRED trajectories (the bundled valid_seen) in the built-in simulator, with
//! ray-cast visibility (and the earlier render-based rule), and checks the totals against the
//! figures ALFRED's own data gives (docs/alfred.md §13).

use agent::replay::{replay_records, replay_trajectory, ReplayReport};
use envs::sim::Visibility;
use integration_tests::{simulator, simulator_with, valid_seen};

#[test]
fn valid_seen_expert_replay_reaches_the_goals() {
    let trajectories = valid_seen();
    let mut sim = simulator();
    let replays: Vec<_> = trajectories
        .iter()
        .map(|t| replay_trajectory(&mut sim, t, &t.task))
        .collect();
    let report = ReplayReport::from_replays(&replays, 0.0);
    assert_eq!(report.trajectories, 251);
    assert_eq!(report.episodes, 820);
    // Σ ts over the 820 episodes is 2,109 in ALFRED's task definitions.
    assert_eq!(report.episode_goal_conditions_total, 2109);
    // Every trajectory and every goal condition (issue 17).
    assert_eq!(
        report.succeeded, 251,
        "only {} of 251 succeeded: {:#?}",
        report.succeeded, report.failures
    );
    assert_eq!(report.episode_goal_conditions_met, 2109);
    // Σ L* over episodes is 41,736; every succeeded trajectory ran all its expert steps.
    let expert_steps: usize = trajectories
        .iter()
        .map(|t| t.plan.as_ref().unwrap().low_actions.len() * t.turk_annotations.anns.len())
        .sum();
    assert_eq!(expert_steps, 41_736);
    for (r, t) in replays.iter().zip(&trajectories) {
        if r.succeeded() {
            assert_eq!(
                r.steps,
                t.plan.as_ref().unwrap().low_actions.len(),
                "{}",
                r.task
            );
            assert_eq!(r.progress.met, r.progress.total);
        }
    }
}

#[test]
fn the_rendered_rule_still_replays_valid_seen() {
    // Kept to measure the rays against: 250 of 251 (a toilet paper deep in a cabinet under the
    // counter, whose guessed box hides it).
    let mut sim = simulator_with(Visibility::Rendered);
    let replays: Vec<_> = valid_seen()
        .iter()
        .map(|t| replay_trajectory(&mut sim, t, &t.task))
        .collect();
    let report = ReplayReport::from_replays(&replays, 0.0);
    assert!(report.succeeded >= 250, "{:#?}", report.failures);
}

#[test]
fn parallel_replay_matches_the_sequential_one() {
    let records = envs::alfred::read_records(&agent::data::default_trajectories()).unwrap();
    let sample = &records[..40];
    let parallel = replay_records(sample, &simulator(), |_| {});
    let mut sim = simulator();
    let sequential: Vec<_> = sample
        .iter()
        .map(|r| replay_trajectory(&mut sim, &r.parse().unwrap(), &r.source()))
        .collect();
    let sequential = ReplayReport::from_replays(&sequential, parallel.seconds);
    assert_eq!(parallel, sequential);
}
