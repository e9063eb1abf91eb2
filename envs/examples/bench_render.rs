//! Frames per second of the built-in simulator's renderer at 300×300 (RGB + depth + instance
//! segmentation): every step of the expert replay of the first N bundled valid_seen
//! trajectories, on one thread and then on every core.
//!
//! `cargo run --release -p envs --example bench_render -- [N]`

use std::time::Instant;

use envs::alfred::{expert_actions, Trajectory};
use envs::{Env, Simulator};

mod common;

/// Render every step of `trajectories`; returns (frames, seconds spent rendering).
fn run(sim: &mut Simulator, trajectories: &[Trajectory]) -> (usize, f64) {
    let (mut frames, mut seconds) = (0, 0.0);
    for t in trajectories {
        sim.reset_trajectory(t).expect("reset");
        for action in expert_actions(t).expect("actions") {
            let started = Instant::now();
            let obs = sim.observe().expect("observe");
            seconds += started.elapsed().as_secs_f64();
            frames += usize::from(obs.frame.width == 300);
            sim.step(&action).expect("step");
        }
    }
    (frames, seconds)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let n: usize = std::env::args().nth(1).map_or(Ok(60), |a| a.parse())?;
    let (layouts, constants) = common::statics()?;
    let trajectories = common::valid_seen(n)?;
    let sim = Simulator::new(layouts, constants);

    let (frames, seconds) = run(&mut sim.clone(), &trajectories);
    println!(
        "1 thread: {frames} frames in {seconds:.3} s of rendering = {:.0} frames/s",
        frames as f64 / seconds
    );

    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let chunk = trajectories.len().div_ceil(threads);
    let started = Instant::now();
    let results: Vec<(usize, f64)> = std::thread::scope(|s| {
        let handles: Vec<_> = trajectories
            .chunks(chunk)
            .map(|part| {
                let mut sim = sim.clone();
                s.spawn(move || run(&mut sim, part))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("worker"))
            .collect()
    });
    let wall = started.elapsed().as_secs_f64();
    let frames: usize = results.iter().map(|r| r.0).sum();
    let busiest = results.iter().map(|r| r.1).fold(0.0, f64::max);
    println!(
        "{threads} threads: {frames} frames, busiest thread {busiest:.3} s of rendering = {:.0} frames/s ({wall:.2} s wall including replay)",
        frames as f64 / busiest
    );
    Ok(())
}
