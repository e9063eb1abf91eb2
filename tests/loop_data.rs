//! The loop's queries recorded along real expert trajectories: one at the start of every plan
//! step (in order, ending with Stop), the memory growing along the way, and the frame at a
//! pickup showing the object the expert is about to pick up. The "I saw" frames after the
//! expert's interactions, which show the states those interactions made.

use std::sync::Arc;

use agent::data::{self, StaticData};
use envs::alfred::{ground_truth_plan, StepAction};
use envs::Simulator;
use integration_tests::valid_seen;
use planner::loop_data::{interaction_frames, loop_steps};
use planner::saw::{SawFormat, SawReader};
use planner::semantic::class_phrase;

#[test]
fn every_plan_step_is_asked_once_in_order_with_the_memory_so_far() {
    let statics = StaticData::load(&data::default_dir()).unwrap();
    let mut sim = Simulator::new(Arc::clone(&statics.layouts), Arc::clone(&statics.constants));
    let mut tokens = agent::planning::tokenizer_3d(planner::tokens::TokenRecipe::PAPER).unwrap();
    let reader = SawReader::new(envs::classes::names());
    let (mut pickups, mut pickups_seen, mut again) = (0, 0, 0);
    let trajectories = valid_seen();
    for t in trajectories.iter().step_by(25) {
        let plan = ground_truth_plan(t, &statics.constants).unwrap();
        let steps: Vec<_> = plan.steps().cloned().collect();
        let records = loop_steps(&mut sim, &mut tokens, t, &plan, SawFormat::Grounded).unwrap();
        assert!(!records.is_empty(), "{} did not replay", t.task);
        let asked: Vec<usize> = records
            .iter()
            .filter(|r| !r.again)
            .map(|r| r.done)
            .collect();
        // Every step with actions of its own is asked once, in order; Stop comes last.
        assert!(
            asked.windows(2).all(|w| w[0] < w[1]),
            "{}: {asked:?}",
            t.task
        );
        assert_eq!(asked.last(), Some(&steps.len()), "{}", t.task);
        assert!(
            asked.len() * 10 >= (steps.len() + 1) * 9,
            "{}: {asked:?}",
            t.task
        );
        // The memory only grows from the look-around on (the voxels seen stay remembered).
        let first = &records[0].scene;
        let last = &records[records.len() - 1].scene;
        assert!(!first.is_empty() && first != last, "{}", t.task);
        for r in &records {
            again += usize::from(r.again);
            if let Some(step) = steps
                .get(r.done)
                .filter(|s| s.is(StepAction::PickupObject) && !r.again)
            {
                pickups += 1;
                let items = reader.items(&r.description);
                let object = class_phrase(&step.object);
                pickups_seen += usize::from(items.iter().any(|i| i.class == object));
            }
        }
    }
    assert!(pickups >= 10, "{pickups}");
    // The expert stands before the object it is about to pick up.
    assert!(
        pickups_seen * 10 >= pickups * 7,
        "{pickups_seen} of {pickups}"
    );
    assert!(again > 0, "no Navigation was asked again mid-walk");
}

#[test]
fn frames_after_interactions_show_the_state_they_made() {
    let statics = StaticData::load(&data::default_dir()).unwrap();
    let mut sim = Simulator::new(Arc::clone(&statics.layouts), Arc::clone(&statics.constants));
    let mut tokens = agent::planning::tokenizer_3d(planner::tokens::TokenRecipe::PAPER).unwrap();
    let (mut opened, mut shown_open, mut frames) = (0, 0, 0);
    for t in valid_seen().iter().step_by(7) {
        let actions = envs::alfred::expert_actions(t).unwrap();
        let interactions: Vec<&envs::Action> =
            actions.iter().filter(|a| a.target().is_some()).collect();
        // A cap above the interactions' count takes every one, then seven look-around frames.
        let cap = interactions.len() + 3;
        let got = interaction_frames(&mut sim, &mut tokens, t, SawFormat::Grounded, cap).unwrap();
        assert_eq!(got.len(), cap, "{}", t.task);
        // A cap of two takes the first interaction and the one halfway.
        let two = interaction_frames(&mut sim, &mut tokens, t, SawFormat::Grounded, 2).unwrap();
        assert_eq!(two[0], got[0], "{}", t.task);
        assert_eq!(two[1], got[interactions.len() / 2], "{}", t.task);
        for (f, a) in got.iter().zip(&interactions) {
            frames += 1;
            assert!(!f.features.is_empty(), "{}", t.task);
            let envs::Action::Open(id) = a else { continue };
            let class = id.0.split('|').next().unwrap_or_default();
            // One fridge or microwave per kitchen: its item is the opened one.
            let phrase = match class {
                "Fridge" => "fridge",
                "Microwave" => "microwave",
                _ => continue,
            };
            if let Some(item) = f
                .description
                .split("; ")
                .find(|i| i.starts_with(&format!("a {phrase}")))
            {
                opened += 1;
                shown_open += usize::from(item.contains(", open,"));
            }
        }
    }
    assert!(frames >= 100, "{frames}");
    assert!(opened >= 5, "{opened}");
    assert_eq!(
        shown_open, opened,
        "an opened fridge or microwave described as closed"
    );
}
