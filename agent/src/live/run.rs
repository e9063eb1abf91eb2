//! One live episode on a thread of its own: the agent loop with hooks that stream each step to
//! the client and wait at the client's gate, then the episode log saved for the viewer.

use std::cell::{Cell, RefCell};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use envs::alfred::{Episode, Goal};
use tokio::sync::mpsc;

use super::events::{end_info, step_info, Event, StartInfo};
use super::session::Control;
use super::Shared;
use crate::episode::{run_episode_with, Hooks, LoopOptions, Planner, StepView};

/// What a client asked to run.
pub struct Job {
    pub id: String,
    pub episode: Episode,
    /// Index into the server's planners.
    pub planner: usize,
    /// The client's own instruction (`None`: the annotation's).
    pub goal: Option<String>,
}

/// Gives the episode's place back however its thread ends, a panic included.
struct Place<'a> {
    shared: &'a Shared,
    id: String,
}

impl Drop for Place<'_> {
    fn drop(&mut self) {
        self.shared.registry.close(&self.id);
    }
}

/// How long an episode waits for a client that reads nothing before it stops.
const SEND_PATIENCE: Duration = Duration::from_secs(60);

/// Hands `event` to the client's stream; false (and the episode stopped) when the client is
/// gone, has stopped the episode, or has read nothing for [`SEND_PATIENCE`].
fn send(tx: &mpsc::Sender<Event>, control: &Control, event: Event) -> bool {
    let start = Instant::now();
    let mut event = event;
    loop {
        match tx.try_send(event) {
            Ok(()) => return true,
            Err(mpsc::error::TrySendError::Full(e))
                if !control.is_stopped() && start.elapsed() < SEND_PATIENCE =>
            {
                event = e;
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(_) => {
                control.stop();
                return false;
            }
        }
    }
}

/// Runs `job` to its end (or until stopped), streams it on `tx`, and gives its place back
/// whatever happens.
pub fn run(shared: Arc<Shared>, control: Arc<Control>, job: Job, tx: mpsc::Sender<Event>) {
    let _place = Place {
        shared: &shared,
        id: job.id.clone(),
    };
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        run_inner(&shared, &control, job, &tx)
    }));
    let message = match outcome {
        Ok(Ok(())) => return,
        Ok(Err(e)) => format!("{e:#}"),
        Err(_) => "the episode stopped on an internal error (a panic); see the server's log".into(),
    };
    shared.registry.close(&_place.id);
    // Its place is free already; the client still hears why.
    send(&tx, &control, Event::Error { message });
}

fn run_inner(shared: &Shared, control: &Control, job: Job, tx: &mpsc::Sender<Event>) -> Result<()> {
    let started = Instant::now();
    let named = &shared.planners[job.planner];
    let planner = named
        .model
        .as_deref()
        .map_or(Planner::Oracle, Planner::SceneLlm);
    let episode = &job.episode;
    let t = &episode.trajectory;
    let annotation = episode.goal_instruction().to_string();
    let goal = job.goal.clone().unwrap_or_else(|| annotation.clone());
    // A client gone away stops its episode at the next step.
    let tell = |e: Event| {
        send(tx, control, e);
    };
    tell(Event::Start(StartInfo {
        id: job.id.clone(),
        task: t.task.clone(),
        repeat: episode.repeat_idx,
        task_type: t.task_type.clone().unwrap_or_default(),
        planner: named.name.clone(),
        own_instruction: goal != annotation,
        goal: goal.clone(),
        annotation,
        goal_conditions_total: Goal::from_trajectory(t)?.total(),
    }));
    let steps = Cell::new(0usize);
    // A picture that cannot be made ends the episode with that error.
    let failed: RefCell<Option<anyhow::Error>> = RefCell::new(None);
    let hooks = Hooks {
        goal: Some(goal),
        gate: Some(Box::new(|| control.pass())),
        on_plan: Some(Box::new(|saw: &str, step: &envs::alfred::PlanStep| {
            tell(Event::Plan {
                n: steps.get() + 1,
                saw: saw.to_string(),
                step: step.to_string(),
            })
        })),
        on_step: Some(Box::new(|v: &StepView<'_>| {
            steps.set(steps.get() + 1);
            match step_info(steps.get(), v, started.elapsed().as_secs_f64()) {
                Ok(info) => tell(Event::Step(Box::new(info))),
                Err(e) => {
                    *failed.borrow_mut() = Some(e);
                    control.stop();
                }
            }
        })),
    };
    let mut sim = envs::Simulator::new(
        shared.statics.layouts.clone(),
        shared.statics.constants.clone(),
    );
    let (result, records) = run_episode_with(
        &mut sim,
        episode,
        &shared.statics.constants,
        &planner,
        &LoopOptions::default(),
        hooks,
    )?;
    if let Some(e) = failed.into_inner() {
        return Err(e);
    }
    // Every episode's log is kept, stopped ones too: the viewer opens any of them.
    let dir = shared.out.join(&job.id);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    crate::episode_log::write_log(
        &dir.join("log.jsonl"),
        &shared.data,
        &named.name,
        &records,
        &result,
    )?;
    // Before the end is told: the page's link to the viewer works at once, and a client that
    // starts another episode on hearing it finds the place free.
    shared.registry.finished_in(&job.id, dir);
    shared.registry.close(&job.id);
    tell(Event::End(end_info(
        &result,
        records.len(),
        format!("/view/{}/", job.id),
        crate::viewer::episode_id(&t.task, episode.repeat_idx),
    )));
    Ok(())
}
