//! Seen places in the loop: a Navigation before a pickup goes where the frames showed the
//! object resting, where the model alone guesses another place.

mod common;

use agent::episode::{run_episode, LoopOptions, Planner};
use envs::alfred::ground_truth_plan;
use envs::Simulator;

#[test]
#[allow(clippy::unwrap_used)]
fn the_walk_to_a_pickup_goes_where_the_look_around_showed_the_object() {
    // Annotation 0: "Examine the credit card by the light of the lamp." names no place.
    let (statics, planner, episode) =
        common::bundled_episode("look_at_obj_in_light-CreditCard-None-FloorLamp-207");
    // Where the card is, from the data: the expert walks to the coffee table.
    let truth = ground_truth_plan(&episode.trajectory, &statics.constants)
        .unwrap()
        .to_plan_string();
    assert_eq!(
        truth,
        "Navigation coffeetable, PickupObject creditcard, Navigation floorlamp, ToggleObjectOn \
         floorlamp"
    );
    let run = |seen_places: bool| {
        let mut sim = Simulator::new(statics.layouts.clone(), statics.constants.clone());
        run_episode(
            &mut sim,
            &episode,
            &statics.constants,
            &Planner::SceneLlm(&planner),
            &LoopOptions {
                seen_places,
                ..LoopOptions::default()
            },
        )
        .unwrap()
        .0
    };
    // The model alone guesses the armchair; the card was seen on the coffee table.
    let guessed = run(false);
    assert!(
        guessed.executed_plan.starts_with("Navigation armchair"),
        "{}",
        guessed.executed_plan
    );
    assert!(!guessed.plan_match);
    let seen = run(true);
    assert_eq!(seen.executed_plan, truth);
    assert!(seen.plan_match && seen.success, "{}", seen.ended_because);
}
