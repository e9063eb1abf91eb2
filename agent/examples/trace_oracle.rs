//! The oracle plan on one episode, traced: every low-level action with its outcome, and for
//! each object of the classes the plan names where it truly is and, frame by frame, how many
//! of its pixels show, how far it is and whether the simulator would let the agent act on it.
//! A tool for working through the controller's failures (what the controller itself never
//! reads: the simulator's state).
//!
//! `cargo run --release -p agent --example trace_oracle -- DATA TASK-SUBSTRING [REPEAT]`

use std::collections::BTreeSet;

use agent::episode::{run_episode, LoopOptions, Planner};
use anyhow::{bail, Result};
use envs::alfred::{ground_truth_plan, Episode};
use envs::{Action, Env, Observation, StepOutcome, WorldState};

struct Traced<E> {
    inner: E,
    classes: BTreeSet<String>,
    n: usize,
}

impl<E: Env> Traced<E> {
    fn report(&self, obs: &Observation) -> Result<()> {
        let world = self.inner.world_state()?;
        let cam = obs.camera.position;
        let mut pixels = vec![0usize; obs.instances.len()];
        for &i in &obs.frame.instance {
            if let Some(p) = pixels.get_mut(i as usize) {
                *p += 1;
            }
        }
        let mut parts = Vec::new();
        for o in &world.objects {
            if !self.classes.contains(&o.object_type.to_ascii_lowercase()) {
                continue;
            }
            let px: usize = obs
                .instances
                .iter()
                .zip(&pixels)
                .filter(|(inst, _)| inst.object.as_ref() == Some(&o.id))
                .map(|(_, n)| n)
                .sum();
            let d = (o.position[0] - cam.x).hypot(o.position[2] - cam.z);
            if px > 0 || o.visible {
                parts.push(format!(
                    "{} {}px d{:.2} dy{:+.2}{}",
                    short(o.id.as_str()),
                    px,
                    d,
                    o.position[1] - cam.y,
                    if o.visible { " VIS" } else { "" }
                ));
            }
        }
        println!(
            "      [{}] cell {:?} h{} hz{}  {}",
            self.n,
            obs.pose.cell,
            obs.pose.heading,
            obs.pose.horizon_deg,
            parts.join(" | ")
        );
        Ok(())
    }
}

fn short(id: &str) -> String {
    let mut it = id.split('|');
    let class = it.next().unwrap_or(id);
    let rest: Vec<&str> = it.collect();
    format!("{class}({})", rest.join(","))
}

impl<E: Env> Env for Traced<E> {
    fn reset(&mut self, episode: &Episode) -> envs::Result<envs::Pose> {
        self.inner.reset(episode)
    }
    fn step(&mut self, action: &Action) -> envs::Result<StepOutcome> {
        let out = self.inner.step(action)?;
        self.n += 1;
        match &out.failure {
            Some(f) => println!("    {:?} FAILED: {f}", action),
            None => println!("    {:?}", action),
        }
        if let Ok(obs) = self.inner.observe() {
            let _ = self.report(&obs);
        }
        Ok(out)
    }
    fn world_state(&self) -> envs::Result<WorldState> {
        self.inner.world_state()
    }
    fn observe(&self) -> envs::Result<Observation> {
        self.inner.observe()
    }
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(data), Some(pattern)) = (args.get(1), args.get(2)) else {
        bail!("usage: trace_oracle DATA TASK-SUBSTRING [REPEAT]");
    };
    let repeat: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(0);
    let statics = agent::data::StaticData::load(&agent::data::data_dir_or_bundled(None)?)?;
    let trajectory = agent::data::find_trajectory(std::path::Path::new(data), pattern)?;
    let episode = Episode {
        trajectory: std::sync::Arc::new(trajectory),
        repeat_idx: repeat,
    };
    let truth = ground_truth_plan(&episode.trajectory, &statics.constants)?;
    let plan: Vec<String> = truth.steps().map(ToString::to_string).collect();
    println!("{}\nplan: {}", episode.trajectory.task, plan.join(", "));
    let classes: BTreeSet<String> = truth
        .steps()
        .flat_map(|s| {
            [Some(s.object.clone()), s.receptacle.clone()]
                .into_iter()
                .flatten()
                .map(|c| agent::controller::mask::frame_class(&c))
        })
        .collect();
    let sim = envs::Simulator::new(statics.layouts.clone(), statics.constants.clone());
    let mut env = Traced {
        inner: sim,
        classes,
        n: 0,
    };
    env.reset(&episode)?;
    let start = env.inner.world_state()?;
    println!("start pose {:?}", start.agent);
    for o in &start.objects {
        if env.classes.contains(&o.object_type.to_ascii_lowercase()) {
            println!(
                "  {} at ({:.2}, {:.2}, {:.2}) in {:?}",
                short(o.id.as_str()),
                o.position[0],
                o.position[1],
                o.position[2],
                o.parent_receptacles
            );
        }
    }
    let (result, log) = run_episode(
        &mut env,
        &episode,
        &statics.constants,
        &Planner::Oracle,
        &LoopOptions::default(),
    )?;
    for r in &log {
        println!(
            "{} ({} actions){}",
            r.step,
            r.actions.len(),
            r.failure
                .as_ref()
                .map(|f| format!(" FAILED: {f}"))
                .unwrap_or_default()
        );
    }
    println!(
        "{}: {}/{} ({})",
        if result.success { "SUCCESS" } else { "FAILURE" },
        result.goal_conditions_met,
        result.goal_conditions_total,
        result.ended_because
    );
    Ok(())
}
