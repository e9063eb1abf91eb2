//! Time per visibility query of each rule: at every expert step of the first N bundled
//! valid_seen trajectories, `world_state` asks whether each object is visible; the geometric
//! rule (no occlusion, no geometry) is the baseline that the snapshot's other work costs, so
//! (rule − geometric) / queries is the time one query adds. One thread.
//!
//! `cargo run --release -p envs --example bench_visibility -- [N]`

use std::time::Instant;

use envs::alfred::{expert_actions, Trajectory};
use envs::sim::Visibility;
use envs::{Env, Simulator};

mod common;

/// (queries, visible answers, seconds in `world_state`).
fn run(sim: &mut Simulator, trajectories: &[Trajectory]) -> (usize, usize, f64) {
    let (mut queries, mut visible, mut seconds) = (0, 0, 0.0);
    for t in trajectories {
        sim.reset_trajectory(t).expect("reset");
        for action in expert_actions(t).expect("actions") {
            let started = Instant::now();
            let world = sim.world_state().expect("world state");
            seconds += started.elapsed().as_secs_f64();
            queries += world.objects.len();
            visible += world.objects.iter().filter(|o| o.visible).count();
            sim.step(&action).expect("step");
        }
    }
    (queries, visible, seconds)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let n: usize = std::env::args().nth(1).map_or(Ok(60), |a| a.parse())?;
    let (layouts, constants) = common::statics()?;
    let trajectories = common::valid_seen(n)?;
    let mut baseline = None;
    for rule in [
        Visibility::Geometric,
        Visibility::Rays,
        Visibility::Rendered,
    ] {
        let mut sim = Simulator::new(layouts.clone(), constants.clone()).with_visibility(rule);
        let (queries, visible, seconds) = run(&mut sim, &trajectories);
        let base = *baseline.get_or_insert(seconds);
        println!(
            "{rule:?}: {queries} queries ({visible} visible) in {seconds:.3} s; \
             {:.2} µs per query over the geometric baseline",
            (seconds - base) / queries as f64 * 1e6
        );
    }
    Ok(())
}
