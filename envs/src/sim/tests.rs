//! Action rules on a hand-built scene: each action's success and each failure reason.
//!
//! The scene (metres; the agent starts at the origin facing +z, horizon 30°):
//! a counter centred at (0, 0.9, 1.5) holding an apple, a knife, a plate and a mug; a fridge at
//! (1.5, 0, 0) with a second mug inside; a sink basin and faucet at x ≈ −1.5; a microwave and a
//! desk lamp on the counter.

use std::sync::Arc;

use serde_json::json;

use super::Simulator;
use crate::action::Action;
use crate::alfred::{Constants, Layouts, Trajectory};
use crate::env::{ActionFailure, Env};
use crate::object::ObjectId;

const COUNTER: &str = "CounterTop|+00.00|+00.90|+01.50";
const FRIDGE: &str = "Fridge|+01.50|+00.00|+00.00";
const BASIN: &str = "Sink|-01.50|+00.90|+00.00|SinkBasin";
const FAUCET: &str = "Faucet|-01.70|+01.00|+00.00";
const MICROWAVE: &str = "Microwave|+00.50|+01.00|+01.45";
const LAMP: &str = "DeskLamp|-00.50|+01.00|+01.45";
const APPLE: &str = "Apple|+00.00|+00.95|+01.00";
const KNIFE: &str = "Knife|-00.60|+00.91|+01.00";
const PLATE: &str = "Plate|+00.60|+00.91|+01.00";
const MUG: &str = "Mug|-00.30|+00.95|+01.00";
const COLD_MUG: &str = "Mug|+01.50|+01.00|+00.00";

fn id(s: &str) -> ObjectId {
    ObjectId(s.to_string())
}

fn pose(name: &str, x: f64, y: f64, z: f64) -> serde_json::Value {
    json!({"objectName": name, "position": {"x": x, "y": y, "z": z}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.0}})
}

fn scene(dirty: bool) -> Simulator {
    let (mut sim, trajectory) = scene_parts(dirty, "Apple_1");
    sim.reset_trajectory(&trajectory).unwrap();
    sim
}

fn scene_parts(dirty: bool, apple_name: &str) -> (Simulator, Trajectory) {
    let reachable: Vec<[f64; 2]> = (-4..=4)
        .flat_map(|x| (-4..=2).map(move |z| [f64::from(x) * 0.25, f64::from(z) * 0.25]))
        .collect();
    let receptacle_poses: serde_json::Map<String, serde_json::Value> =
        [COUNTER, FRIDGE, BASIN, FAUCET, MICROWAVE, LAMP]
            .iter()
            .map(|k| (k.to_string(), json!([0.0, 0.0, 0, 30])))
            .collect();
    let layout = json!({"FloorPlan999": {
        "floor_plan": "FloorPlan999", "reachable": reachable, "object_types": [],
        "receptacle_poses": receptacle_poses}});
    let layouts = Layouts(serde_json::from_value(layout).unwrap());
    let constants: Constants =
        serde_json::from_str(include_str!("../../../data/alfred/constants.json")).unwrap();
    let trajectory: Trajectory = serde_json::from_value(json!({
        "task": "hand-built/trial", "split": "test", "task_id": "trial",
        "task_type": "pick_and_place_simple",
        "scene": {"dirty_and_empty": dirty, "floor_plan": "FloorPlan999", "scene_num": 999,
            "init_action": {"action": "TeleportFull", "x": 0.0, "y": 0.9, "z": 0.0,
                "rotation": 0, "horizon": 30},
            "object_poses": [pose(apple_name, 0.0, 0.95, 1.0), pose("Knife_1", -0.6, 0.91, 1.0),
                pose("Plate_1", 0.6, 0.91, 1.0), pose("Mug_1", -0.3, 0.95, 1.0),
                pose("Mug_1", 1.5, 1.0, 0.0)],
            "object_toggles": [{"objectType": "DeskLamp", "isOn": false}]},
        "turk_annotations": {"anns": []}
    }))
    .unwrap();
    (
        Simulator::new(Arc::new(layouts), Arc::new(constants)),
        trajectory,
    )
}

/// Step and return the failure, if any.
fn step(sim: &mut Simulator, action: Action) -> Option<ActionFailure> {
    sim.step(&action).unwrap().failure
}

fn ok(sim: &mut Simulator, actions: impl IntoIterator<Item = Action>) {
    for a in actions {
        let text = a.to_string();
        assert_eq!(step(sim, a), None, "{text} should succeed");
    }
}

fn contents(sim: &Simulator, receptacle: &str) -> Vec<String> {
    let w = sim.world_state().unwrap();
    let r = w.object(&id(receptacle)).unwrap();
    r.receptacle_object_ids
        .iter()
        .map(|i| i.0.clone())
        .collect()
}

#[test]
fn stepping_before_reset_is_an_error() {
    let sim = scene(false);
    let mut fresh = Simulator::new(Arc::clone(&sim.layouts), Arc::clone(&sim.constants));
    assert!(fresh.step(&Action::MoveAhead).is_err());
    assert!(fresh.world_state().is_err());
}

#[test]
fn an_unknown_object_type_is_a_clear_error() {
    let (mut sim, trajectory) = scene_parts(false, "Unicorn_1");
    let err = sim.reset_trajectory(&trajectory).unwrap_err().to_string();
    assert!(
        err.contains("Unicorn") && err.contains("hand-built/trial"),
        "{err}"
    );
    let (mut sim, mut trajectory) = scene_parts(false, "Apple_1");
    trajectory.scene.floor_plan = "FloorPlan0".into();
    let err = sim.reset_trajectory(&trajectory).unwrap_err().to_string();
    assert!(err.contains("FloorPlan0"), "{err}");
}

#[test]
fn moves_stop_where_the_grid_ends() {
    let mut sim = scene(false);
    // Reachable z runs to cell 2; cell 3 (z = 0.75 m) is the counter's front edge.
    ok(&mut sim, [Action::MoveAhead, Action::MoveAhead]);
    let out = sim.step(&Action::MoveAhead).unwrap();
    assert_eq!(out.failure, Some(ActionFailure::Blocked));
    assert_eq!(out.pose.cell, (0, 2));
    // Backwards: reachable runs to cell −4, and the free neighbour ring admits cell −5.
    ok(&mut sim, [Action::RotateRight, Action::RotateRight]);
    ok(&mut sim, (0..7).map(|_| Action::MoveAhead));
    assert_eq!(sim.agent_pose().unwrap().cell, (0, -5));
    assert_eq!(
        step(&mut sim, Action::MoveAhead),
        Some(ActionFailure::Blocked)
    );
    ok(&mut sim, [Action::RotateRight]);
    assert_eq!(sim.agent_pose().unwrap().heading, 3);
    ok(&mut sim, [Action::RotateLeft, Action::RotateLeft]);
    assert_eq!(sim.agent_pose().unwrap().heading, 1);
}

#[test]
fn horizon_stays_within_thor_limits() {
    let mut sim = scene(false);
    ok(&mut sim, [Action::LookDown, Action::LookDown]);
    assert_eq!(sim.agent_pose().unwrap().horizon_deg, 60);
    assert_eq!(
        step(&mut sim, Action::LookDown),
        Some(ActionFailure::HorizonLimit { horizon_deg: 75 })
    );
    ok(&mut sim, (0..6).map(|_| Action::LookUp));
    assert_eq!(sim.agent_pose().unwrap().horizon_deg, -30);
    assert_eq!(
        step(&mut sim, Action::LookUp),
        Some(ActionFailure::HorizonLimit { horizon_deg: -45 })
    );
}

#[test]
fn pickup_and_put_rules() {
    let mut sim = scene(false);
    assert_eq!(
        contents(&sim, COUNTER).len(),
        4,
        "the counter starts with its four objects"
    );
    assert_eq!(
        step(&mut sim, Action::Put(id(COUNTER))),
        Some(ActionFailure::HandEmpty)
    );
    assert_eq!(
        step(&mut sim, Action::Pickup(id("Apple|+09.00|+00.95|+01.00"))),
        Some(ActionFailure::NoSuchObject {
            object: id("Apple|+09.00|+00.95|+01.00")
        })
    );
    assert!(matches!(
        step(&mut sim, Action::Pickup(id(COUNTER))),
        Some(ActionFailure::Unsupported { .. })
    ));
    ok(&mut sim, [Action::Pickup(id(APPLE))]);
    assert_eq!(sim.world_state().unwrap().inventory, vec![id(APPLE)]);
    assert_eq!(
        step(&mut sim, Action::Pickup(id(KNIFE))),
        Some(ActionFailure::HandFull { holding: id(APPLE) })
    );
    assert!(!contents(&sim, COUNTER).contains(&APPLE.to_string()));
    // A lamp is not a receptacle; a plate does not fit into a mug and a mug may not hold one.
    assert!(matches!(
        step(&mut sim, Action::Put(id(LAMP))),
        Some(ActionFailure::Unsupported { .. })
    ));
    ok(
        &mut sim,
        [Action::Put(id(COUNTER)), Action::Pickup(id(PLATE))],
    );
    assert_eq!(
        step(&mut sim, Action::Put(id(MUG))),
        Some(ActionFailure::NotAllowedIn {
            object: id(PLATE),
            receptacle: id(MUG)
        })
    );
    ok(&mut sim, [Action::Put(id(COUNTER))]);
    assert!(contents(&sim, COUNTER).contains(&APPLE.to_string()));
    assert!(sim.world_state().unwrap().inventory.is_empty());
}

#[test]
fn targets_must_be_in_view_and_within_reach() {
    let mut sim = scene(false);
    ok(&mut sim, [Action::RotateRight, Action::RotateRight]);
    assert_eq!(
        step(&mut sim, Action::Pickup(id(APPLE))),
        Some(ActionFailure::NotVisible { object: id(APPLE) })
    );
    // Back at the start but 1.25 m further from the counter: the apple is out of reach.
    ok(
        &mut sim,
        [Action::MoveAhead, Action::MoveAhead, Action::MoveAhead],
    );
    ok(
        &mut sim,
        [Action::RotateRight, Action::RotateRight, Action::LookUp],
    );
    assert_eq!(sim.agent_pose().unwrap().cell, (0, -3));
    assert_eq!(
        step(&mut sim, Action::Pickup(id(APPLE))),
        Some(ActionFailure::NotVisible { object: id(APPLE) })
    );
}

#[test]
fn containers_hide_and_guard_their_contents_and_cool_on_close() {
    let mut sim = scene(false);
    ok(&mut sim, [Action::RotateRight]);
    assert_eq!(
        step(&mut sim, Action::Pickup(id(COLD_MUG))),
        Some(ActionFailure::NotVisible {
            object: id(COLD_MUG)
        })
    );
    assert!(matches!(
        step(&mut sim, Action::Close(id(FRIDGE))),
        Some(ActionFailure::AlreadyInState { .. })
    ));
    assert!(matches!(
        step(&mut sim, Action::Open(id(APPLE))),
        Some(ActionFailure::Unsupported { .. })
    ));
    ok(&mut sim, [Action::Open(id(FRIDGE))]);
    assert!(matches!(
        step(&mut sim, Action::Open(id(FRIDGE))),
        Some(ActionFailure::AlreadyInState { .. })
    ));
    ok(
        &mut sim,
        [Action::Pickup(id(COLD_MUG)), Action::Close(id(FRIDGE))],
    );
    assert!(
        sim.world_state().unwrap().cooled.is_empty(),
        "an empty fridge cools nothing"
    );
    assert_eq!(
        step(&mut sim, Action::Put(id(FRIDGE))),
        Some(ActionFailure::ReceptacleClosed {
            receptacle: id(FRIDGE)
        })
    );
    ok(
        &mut sim,
        [
            Action::Open(id(FRIDGE)),
            Action::Put(id(FRIDGE)),
            Action::Close(id(FRIDGE)),
        ],
    );
    let w = sim.world_state().unwrap();
    assert!(w.cooled.contains(&id(COLD_MUG)));
    let mug = w.object(&id(COLD_MUG)).unwrap();
    assert_eq!(mug.parent_receptacles, vec![id(FRIDGE)]);
    assert!(!mug.visible, "shut in the fridge");
}

#[test]
fn slicing_needs_a_knife_and_yields_pieces_in_place() {
    let mut sim = scene(false);
    assert_eq!(
        step(&mut sim, Action::Slice(id(APPLE))),
        Some(ActionFailure::NoKnife)
    );
    ok(&mut sim, [Action::Pickup(id(KNIFE))]);
    assert!(matches!(
        step(&mut sim, Action::Slice(id(PLATE))),
        Some(ActionFailure::Unsupported { .. })
    ));
    ok(&mut sim, [Action::Slice(id(APPLE))]);
    assert_eq!(
        step(&mut sim, Action::Slice(id(APPLE))),
        Some(ActionFailure::AlreadyInState {
            object: id(APPLE),
            state: "sliced".into()
        })
    );
    let w = sim.world_state().unwrap();
    let pieces: Vec<_> = w
        .objects
        .iter()
        .filter(|o| o.object_type == "AppleSliced")
        .collect();
    assert_eq!(pieces.len(), 2);
    assert_eq!(pieces[0].id.0, format!("{APPLE}|AppleSliced_1"));
    assert!(pieces
        .iter()
        .all(|p| p.parent_receptacles == vec![id(COUNTER)] && p.pickupable));
    assert!(w.object(&id(APPLE)).unwrap().is_sliced);
}

#[test]
fn microwave_heats_its_contents_when_switched_on() {
    let mut sim = scene(false);
    ok(
        &mut sim,
        [
            Action::Pickup(id(APPLE)),
            Action::Open(id(MICROWAVE)),
            Action::Put(id(MICROWAVE)),
        ],
    );
    ok(
        &mut sim,
        [
            Action::Close(id(MICROWAVE)),
            Action::ToggleOn(id(MICROWAVE)),
        ],
    );
    assert!(matches!(
        step(&mut sim, Action::ToggleOn(id(MICROWAVE))),
        Some(ActionFailure::AlreadyInState { .. })
    ));
    ok(&mut sim, [Action::ToggleOff(id(MICROWAVE))]);
    assert!(matches!(
        step(&mut sim, Action::ToggleOff(id(MICROWAVE))),
        Some(ActionFailure::AlreadyInState { .. })
    ));
    let w = sim.world_state().unwrap();
    assert_eq!(w.heated.iter().collect::<Vec<_>>(), vec![&id(APPLE)]);
    assert!(matches!(
        step(&mut sim, Action::ToggleOn(id(APPLE))),
        Some(ActionFailure::Unsupported { .. })
    ));
}

#[test]
fn lamps_toggle_and_report_visibility() {
    let mut sim = scene(false);
    ok(&mut sim, [Action::ToggleOn(id(LAMP))]);
    let w = sim.world_state().unwrap();
    let lamp = w.object(&id(LAMP)).unwrap();
    assert!(lamp.is_toggled && lamp.visible);
}

#[test]
fn faucet_cleans_what_lies_in_the_nearest_visible_basin() {
    let mut sim = scene(true);
    assert!(
        sim.world_state()
            .unwrap()
            .object(&id(MUG))
            .unwrap()
            .is_dirty
    );
    ok(
        &mut sim,
        [
            Action::Pickup(id(MUG)),
            Action::RotateLeft,
            Action::MoveAhead,
        ],
    );
    ok(
        &mut sim,
        [Action::Put(id(BASIN)), Action::ToggleOn(id(FAUCET))],
    );
    let w = sim.world_state().unwrap();
    assert!(w.cleaned.contains(&id(MUG)));
    assert!(!w.object(&id(MUG)).unwrap().is_dirty);
    assert_eq!(contents(&sim, BASIN), vec![MUG.to_string()]);
}

#[test]
fn statics_only_the_plan_coordinates_place_are_built() {
    // FloorPlan7's layout lists no StoveBurner; the expert picks the pan up from one, and the
    // plan's coordinateReceptacleObjectId ["StoveBurner", [3.8964, 3.8964, -5.6784, -5.6784,
    // 3.8305896, 3.8305896]] (4× metres) puts it at (0.9741, 0.9576, -1.4196).
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/alfred");
    let layouts = Layouts::load(&dir.join("layouts.json.gz")).unwrap();
    let constants = Constants::load(&dir.join("constants.json")).unwrap();
    assert!(!layouts
        .get("FloorPlan7")
        .unwrap()
        .receptacle_poses
        .keys()
        .any(|k| k.starts_with("StoveBurner")));
    let records = crate::alfred::read_records(&dir.join("valid_seen.jsonl.gz")).unwrap();
    let t = records
        .iter()
        .map(|r| r.parse().unwrap())
        .find(|t: &Trajectory| t.task.contains("Pan-None-DiningTable-7"))
        .unwrap();
    let mut sim = Simulator::new(Arc::new(layouts), Arc::new(constants));
    sim.reset_trajectory(&t).unwrap();
    let burner = id("StoveBurner|+00.97|+00.96|-01.42");
    let b = sim.object_box(&burner).expect("the burner is in the scene");
    assert!(b.contains_xz(0.9741, -1.4196), "{b:?}");
    let state = sim.world_state().unwrap();
    let pan = state
        .objects
        .iter()
        .find(|o| o.id.as_str() == "Pan|+00.97|+00.96|-01.43")
        .unwrap();
    assert_eq!(pan.parent_receptacles.first(), Some(&burner));
}

#[test]
fn a_sink_whose_faucet_the_data_never_names_gets_one() {
    // FloorPlan410 has two sinks, SinkBasins at (-1.42, 0.84, 1.78) and (-2.94, 0.84, 1.78);
    // this trajectory's plan names one faucet, at (-1.42, 0.95, 1.51): 0.27 m from the first.
    // The second sink gets one 0.16 m above its id position.
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/alfred");
    let layouts = Layouts::load(&dir.join("layouts.json.gz")).unwrap();
    let constants = Constants::load(&dir.join("constants.json")).unwrap();
    let records = crate::alfred::read_records(&dir.join("valid_seen.jsonl.gz")).unwrap();
    let t = records
        .iter()
        .map(|r| r.parse().unwrap())
        .find(|t: &Trajectory| {
            t.task
                .contains("SoapBar-None-Toilet-410/trial_T20190906_201148")
        })
        .unwrap();
    let mut sim = Simulator::new(Arc::new(layouts), Arc::new(constants));
    sim.reset_trajectory(&t).unwrap();
    let mut faucets: Vec<String> = sim
        .world_state()
        .unwrap()
        .objects
        .iter()
        .filter(|o| o.id.object_type() == "Faucet")
        .map(|o| o.id.0.clone())
        .collect();
    faucets.sort();
    assert_eq!(
        faucets,
        ["Faucet|-01.42|+00.95|+01.51", "Faucet|-02.94|+01.00|+01.78"]
    );
}
