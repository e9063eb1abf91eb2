//! The grounded "I saw" on real frames, against what the trajectory's own data says: in the
//! frame just before each expert's first pickup, the object it picks up is described as lying
//! on (or in) the receptacle the expert generator recorded for it (`coordinateReceptacleObjectId`).

use envs::alfred::expert_actions;
use envs::{Action, Env};
use integration_tests::{simulator, valid_seen};
use planner::saw::{describe, SawFormat, SawReader};
use planner::semantic::class_phrase;

#[test]
fn the_object_before_the_first_pickup_is_described_on_its_recorded_receptacle() {
    let mut sim = simulator();
    let classes: Vec<&str> = envs::classes::names().collect();
    let reader = SawReader::new(classes.iter().copied());
    let (mut mentioned, mut supported, mut trajectories) = (0, 0, 0);
    for t in valid_seen().iter().take(60) {
        let plan = t.plan.as_ref().unwrap();
        let Some(pickup) = plan
            .high_pddl
            .iter()
            .find(|h| h.planner_action.action == "PickupObject")
        else {
            continue;
        };
        let (Some(object), Some((recep, _))) = (
            pickup.planner_action.coordinate_object_id.as_ref(),
            pickup
                .planner_action
                .coordinate_receptacle_object_id
                .as_ref(),
        ) else {
            continue;
        };
        sim.reset_trajectory(t).unwrap();
        for a in expert_actions(t).unwrap() {
            if matches!(a, Action::Pickup(_)) {
                break;
            }
            sim.step(&a).unwrap();
        }
        trajectories += 1;
        let text = describe(
            &sim.observe().unwrap(),
            &sim.world_state().unwrap(),
            SawFormat::Grounded,
        );
        let items = reader.items(&text);
        let Some(item) = items.iter().find(|i| i.class == class_phrase(&object.0)) else {
            continue;
        };
        mentioned += 1;
        supported += usize::from(item.support.as_deref() == Some(class_phrase(recep).as_str()));
    }
    assert!(trajectories >= 50, "{trajectories}");
    // The object about to be picked up is in view and among the largest eight.
    assert!(
        mentioned * 10 >= trajectories * 6,
        "{mentioned} of {trajectories} mentioned"
    );
    assert!(
        supported * 10 >= mentioned * 9,
        "{supported} of {mentioned} on the recorded receptacle"
    );
}
