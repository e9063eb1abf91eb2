//! The loop with the bundled model: where a step's object never comes into view, the model
//! names another place to look, and the detour stays in the executed plan; a faucet is turned
//! on with the basin it is to clean still in view.

mod common;

use agent::episode::{run_episode, EpisodeResult, HighLevelRecord, LoopOptions, Planner};
use envs::alfred::ground_truth_plan;
use envs::Simulator;

/// The bundled model's loop on `episode`, in the built-in simulator.
#[allow(clippy::unwrap_used)]
fn run_bundled(
    statics: &agent::data::StaticData,
    planner: &agent::planning::SceneLlm,
    episode: &envs::alfred::Episode,
) -> (EpisodeResult, Vec<HighLevelRecord>) {
    let mut sim = Simulator::new(statics.layouts.clone(), statics.constants.clone());
    run_episode(
        &mut sim,
        episode,
        &statics.constants,
        &Planner::SceneLlm(planner),
        &LoopOptions::default(),
    )
    .unwrap()
}

#[test]
#[allow(clippy::unwrap_used)]
fn a_pickup_that_finds_nothing_asks_the_model_for_another_place() {
    // Annotation 0: "move the red cloth from the cabinet to the tub".
    let (statics, planner, episode) =
        common::bundled_episode("pick_and_place_simple-Cloth-None-BathtubBasin-405");
    // Where the cloth is, from the data: the expert walks to a cabinet and opens it first.
    let truth = ground_truth_plan(&episode.trajectory, &statics.constants).unwrap();
    let truth = truth.to_plan_string();
    assert!(
        truth.starts_with("Navigation cabinet, OpenObject cabinet, PickupObject cloth"),
        "{truth}"
    );

    let (result, log) = run_bundled(&statics, &planner, &episode);
    let steps: Vec<&str> = log.iter().map(|r| r.step.as_str()).collect();

    // The bundled model walks elsewhere first (the scenario this covers), where no cloth shows.
    assert!(steps[0].starts_with("Navigation "), "{steps:?}");
    assert_ne!(steps[0], "Navigation cabinet", "{steps:?}");
    let missed = log
        .iter()
        .position(|r| {
            r.step == "PickupObject cloth"
                && r.failure.as_deref() == Some("cloth never came into view")
        })
        .unwrap_or_else(|| panic!("no pickup found nothing: {steps:?}"));
    // The next step is another place, not the same pickup again.
    let next = steps[missed + 1];
    assert!(next.starts_with("Navigation "), "{steps:?}");
    assert_ne!(next, steps[0], "{steps:?}");
    // It finds the cloth in the end, in a cabinet, and the episode succeeds.
    let picked = log
        .iter()
        .position(|r| r.step == "PickupObject cloth" && r.failure.is_none())
        .unwrap_or_else(|| panic!("the cloth was never picked up: {steps:?}"));
    assert!(steps[..picked].contains(&"OpenObject cabinet"), "{steps:?}");
    assert!(result.success, "{}: {steps:?}", result.ended_because);
    // The detour is part of what the agent did: the executed plan is not the ground truth.
    assert!(
        result.executed_plan.starts_with(steps[0]),
        "{}",
        result.executed_plan
    );
    assert!(!result.plan_match);
    assert!(!result.plan_prefix_match);
    assert!(result.parameters_match);
}

#[test]
#[allow(clippy::unwrap_used)]
fn a_faucet_is_turned_on_with_the_basin_still_in_view() {
    // The bundled model's plan here is the expert's: the sponge from the bathtub into the
    // sink, the faucet on and off, the sponge onto the cart. After the put the faucet is
    // above the view; ThorEnv cleans only what lies in a basin in view, so the tilt towards
    // the faucet stops where it first shows (centring it loses the basin: the sponge stays
    // dirty and the episode ends on the cart with one goal condition of three).
    let (statics, planner, episode) =
        common::bundled_episode("pick_clean_then_place_in_recep-DishSponge-None-Cart-401/");
    let (result, log) = run_bundled(&statics, &planner, &episode);
    let steps: Vec<&str> = log.iter().map(|r| r.step.as_str()).collect();
    assert!(steps.contains(&"ToggleObjectOn faucet"), "{steps:?}");
    assert!(result.success, "{}: {steps:?}", result.ended_because);
}
