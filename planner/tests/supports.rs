//! The supports read from the look-around's pixels against the scene's own parent receptacles.

use std::sync::Arc;

use envs::alfred::{read_records, Constants, Layouts};
use envs::{Env, Simulator};
use planner::loop_data::look_around;
use planner::supports::{Places, Supports};

#[test]
#[allow(clippy::unwrap_used)]
fn the_frames_show_what_most_objects_rest_on() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/alfred");
    let layouts = Arc::new(Layouts::load(format!("{dir}/layouts.json.gz").as_ref()).unwrap());
    let constants = Arc::new(Constants::load(format!("{dir}/constants.json").as_ref()).unwrap());
    let places = Places::new(
        &constants.receptacles,
        &constants.movable_receptacles,
        &constants.openable_class_list,
    );
    let records = read_records(format!("{dir}/valid_seen.jsonl.gz").as_ref()).unwrap();
    let mut sim = Simulator::new(layouts, constants.clone());
    let (mut right, mut total, mut objects) = (0usize, 0usize, 0usize);
    // Every tenth trajectory: rooms of all four kinds.
    for r in records.iter().step_by(10) {
        let t = r.parse().unwrap();
        sim.reset_trajectory(&t).unwrap();
        let state = sim.world_state().unwrap();
        let mut supports = Supports::default();
        for f in look_around(&mut sim).unwrap() {
            supports.frame(&f, &places);
        }
        for (id, _) in supports.objects() {
            objects += 1;
            let Some(o) = state.objects.iter().find(|o| &o.id == id) else {
                continue;
            };
            // The truth: the first parent that is a place, through what the object sits in.
            let mut parent = o.parent_receptacles.first().cloned();
            while let Some(p) = parent.clone() {
                if !places.movable.contains(p.object_type()) {
                    break;
                }
                parent = state
                    .objects
                    .iter()
                    .find(|q| q.id == p)
                    .and_then(|q| q.parent_receptacles.first().cloned());
            }
            let Some(p) = parent else { continue };
            let truth = match p.object_type() {
                "Sink" => "SinkBasin",
                "Bathtub" => "BathtubBasin",
                c => c,
            };
            total += 1;
            right += usize::from(supports.of_object(id) == Some(truth));
        }
    }
    let share = right as f64 / total as f64;
    println!("{right} of {total} supports right ({objects} objects with one)");
    assert!(total > 100, "{total} objects with a true parent");
    // 199 of 204 on 2026-12-19: the misses are a shelf read as the stand under it.
    assert!(share > 0.9, "{right} of {total} supports right");
}
