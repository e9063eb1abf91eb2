//! The controller in the built-in simulator: exploring for a class the start frame does not
//! show, and acting only on what it observed.

use std::collections::HashSet;
use std::sync::Arc;

use agent::controller::{mask, Body};
use agent::data::{default_dir, default_trajectories, StaticData};
use envs::alfred::{episodes, read_records, Limits, PlanStep};
use envs::{Env, Simulator};

#[allow(clippy::unwrap_used)]
fn start(task_part: &str) -> (Simulator, envs::alfred::Episode) {
    let statics = StaticData::load(&default_dir()).unwrap();
    let records = read_records(&default_trajectories()).unwrap();
    let t = records
        .iter()
        .map(|r| r.parse().unwrap())
        .find(|t| t.task.contains(task_part))
        .unwrap();
    let episode = episodes(&[Arc::new(t)], None).remove(0);
    let mut sim = Simulator::new(statics.layouts, statics.constants);
    sim.reset(&episode).unwrap();
    (sim, episode)
}

#[test]
#[allow(clippy::unwrap_used)]
fn exploration_finds_a_class_the_start_frame_does_not_show() {
    // This episode starts facing a wall: the first frame shows nothing but wall.
    let (mut sim, _) = start("look_at_obj_in_light-Pillow-None-DeskLamp-302");
    let first = sim.observe().unwrap();
    assert!(
        mask::class_instances(&first, "Bed").is_empty(),
        "no bed pixel at the start"
    );
    let mut body = Body::new(&mut sim, (), Limits::default()).unwrap();
    assert!(!body.map.has_seen("bed"));
    assert!(
        !body.map.frontiers().is_empty(),
        "unknown space borders the start"
    );
    let r = body.navigate("Bed", &HashSet::new()).unwrap();
    assert_eq!(r, Ok(()));
    assert!(body.map.has_seen("bed"));
    assert!(
        !mask::class_mask(&body.obs, "Bed").is_empty(),
        "the bed is in view at the end"
    );
    // Paths run on observed floor only, so walking never bumps into anything here.
    assert!(
        body.log.iter().all(|l| l.failure.is_none()),
        "{:?}",
        body.log
    );
}

#[test]
#[allow(clippy::unwrap_used)]
fn a_pickup_resolves_the_mask_to_the_object_in_view() {
    let (mut sim, _) = start("look_at_obj_in_light-AlarmClock-None-DeskLamp-323");
    let mut body = Body::new(&mut sim, (), Limits::default()).unwrap();
    let step = |a: &str, o: &str| PlanStep {
        action: a.into(),
        object: o.into(),
        receptacle: None,
    };
    assert_eq!(
        body.execute(&step("Navigation", "Dresser")).unwrap(),
        Ok(())
    );
    assert_eq!(
        body.execute(&step("PickupObject", "AlarmClock")).unwrap(),
        Ok(())
    );
    let state = body.env().world_state().unwrap();
    assert_eq!(state.inventory.len(), 1, "something is in hand");
    assert_eq!(state.inventory[0].object_type(), "AlarmClock");
    // A step naming a class that is not in the scene fails as data, within the budget.
    let r = body.execute(&step("Navigation", "Television")).unwrap();
    assert!(r.is_err());
    assert!(body.budget.steps <= 1000);
}
