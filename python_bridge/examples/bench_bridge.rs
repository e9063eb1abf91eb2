//! Per-step cost of the bridge path (Rust → pyo3 → ai2thor → wire → thor-standin) against the
//! direct built-in simulator, on the expert actions of valid_seen trajectories, each step
//! followed by an observation (what the agent does).
//!
//!     cargo build --release -p python_bridge        # thor-standin
//!     VIRTUAL_ENV=… PYO3_PYTHON=… cargo run --release -p python_bridge --features thor \
//!         --example bench_bridge -- [TRAJECTORIES] [SITE_PACKAGES_OF_AI2THOR_2.1.0]
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use envs::alfred::{expert_actions, read_records, Constants, Episode, Layouts};
use envs::{Env, Simulator};
use python_bridge::thor::{ThorConfig, ThorEnv};

struct Timing {
    steps: usize,
    step: Duration,
    observe: Duration,
    reset: Duration,
}

fn run(env: &mut dyn Env, episodes: &[Episode]) -> Timing {
    let mut t = Timing {
        steps: 0,
        step: Duration::ZERO,
        observe: Duration::ZERO,
        reset: Duration::ZERO,
    };
    for e in episodes {
        let start = Instant::now();
        env.reset(e).unwrap();
        t.reset += start.elapsed();
        for action in expert_actions(&e.trajectory).unwrap() {
            let start = Instant::now();
            let outcome = env.step(&action).unwrap();
            t.step += start.elapsed();
            let start = Instant::now();
            std::hint::black_box(env.observe().unwrap());
            t.observe += start.elapsed();
            t.steps += 1;
            if !outcome.succeeded() {
                break;
            }
        }
    }
    t
}

fn ms(d: Duration, n: usize) -> f64 {
    d.as_secs_f64() * 1000.0 / n as f64
}

fn main() {
    let n: usize = std::env::args().nth(1).map_or(20, |a| a.parse().unwrap());
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/alfred");
    let layouts = Arc::new(Layouts::load(&data.join("layouts.json.gz")).unwrap());
    let constants = Arc::new(Constants::load(&data.join("constants.json")).unwrap());
    let records = read_records(&data.join("valid_seen.jsonl.gz")).unwrap();
    let episodes: Vec<Episode> = records
        .iter()
        .take(n)
        .map(|r| Episode {
            trajectory: Arc::new(r.parse().unwrap()),
            repeat_idx: 0,
        })
        .collect();
    let exe = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/release/thor-standin");
    let home = std::env::temp_dir().join("scene-llm-bench-thor-home");
    let site21 = std::env::args().nth(2);
    if site21.is_some() {
        // 2.1.0 insists on a working xdpyinfo when one is on PATH; the stand-in needs no X.
        let bin = home.join("bin");
        std::fs::create_dir_all(&bin).unwrap();
        let _ = std::os::unix::fs::symlink("/usr/bin/which", bin.join("which"));
        std::env::set_var("PATH", &bin);
    }
    let mut thor = ThorEnv::start(ThorConfig {
        home: Some(home),
        python_path: site21.into_iter().map(Into::into).collect(),
        ..ThorConfig::standin(&exe)
    })
    .unwrap();
    let mut direct = Simulator::new(layouts, constants);
    // Warm both (first renders build caches), then measure.
    run(&mut direct, &episodes[..1]);
    run(&mut thor, &episodes[..1]);
    let d = run(&mut direct, &episodes);
    let b = run(&mut thor, &episodes);
    println!(
        "{n} trajectories, {} expert steps (ai2thor {})",
        d.steps,
        thor.version()
    );
    for (name, t) in [("direct", &d), ("bridge", &b)] {
        println!(
            "{name:>6}: step {:.3} ms, observe {:.3} ms, step+observe {:.3} ms per step; reset {:.1} ms",
            ms(t.step, t.steps),
            ms(t.observe, t.steps),
            ms(t.step + t.observe, t.steps),
            ms(t.reset, episodes.len()),
        );
    }
    println!(
        "bridge / direct, step+observe: {:.2}×; overhead {:.3} ms per step",
        (b.step + b.observe).as_secs_f64() / (d.step + d.observe).as_secs_f64(),
        ms(b.step + b.observe, b.steps) - ms(d.step + d.observe, d.steps)
    );
}
