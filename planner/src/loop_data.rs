//! Planning examples as the agent loop meets them: an expert trajectory replayed in the
//! simulator, the scene memory fed every frame (the look-around first, as the loop opens), and
//! at the start of every high-level step what the loop would hand the model then — the memory's
//! tokens so far, the current frame's "I saw", the completed steps — with that step as the
//! target. Static plan sequences only ever show the start frame and the start memory; these
//! teach the model to read a fresh description and a grown memory. A Navigation is also asked
//! again from the middle of its walk, as the loop asks again after a failed step.

use envs::alfred::{expert_actions, Plan, StepAction, Trajectory};
use envs::{Action, Env, Observation, Simulator};

use crate::error::{PlannerError, Result};
use crate::saw::{describe, SawFormat};
use crate::tokens::Tokenizer3d;

/// One query of the loop.
#[derive(Clone, Debug, PartialEq)]
pub struct LoopStep {
    /// Scene tokens (world coordinates) of the memory at that moment.
    pub scene: Vec<f32>,
    /// The current frame's "I saw".
    pub description: String,
    /// How many of the plan's steps are done (the target is step `done`, or `Stop`).
    pub done: usize,
    /// Asked again from the middle of a walk, as after a failed step.
    pub again: bool,
}

/// The look-around at the start pose: four quarter turns at the start horizon, then four more
/// 30° higher (a refused look is just the same frame again). Ends at the start heading, looking
/// 30° higher than at the start.
pub fn look_around(sim: &mut Simulator) -> Result<Vec<Observation>> {
    let mut frames = Vec::with_capacity(8);
    for _ in 0..2 {
        for _ in 0..4 {
            frames.push(sim.observe()?);
            sim.step(&Action::RotateRight)?;
        }
        sim.step(&Action::LookUp)?;
        sim.step(&Action::LookUp)?;
    }
    Ok(frames)
}

/// Which plan step each of the trajectory's low actions belongs to: a GotoLocation subgoal's
/// actions to its Navigation step, any other subgoal's actions to the next of its interactions
/// (the moves and looks before an interaction belong to it).
fn step_of_actions(t: &Trajectory, plan: &Plan) -> Result<Vec<usize>> {
    let bad = |message: String| PlannerError::Table {
        path: t.task.clone().into(),
        message,
    };
    let Some(expert) = &t.plan else {
        return Err(bad("no expert plan".into()));
    };
    // Groups follow high_pddl without NoOp, in order (envs::alfred::plans).
    let groups: Vec<usize> = expert
        .high_pddl
        .iter()
        .filter(|h| h.discrete_action.action != "NoOp")
        .map(|h| h.high_idx)
        .collect();
    if groups.len() != plan.grouped.len() {
        return Err(bad(format!(
            "{} subgoals but {} plan groups",
            groups.len(),
            plan.grouped.len()
        )));
    }
    let mut first = Vec::with_capacity(groups.len());
    let mut n = 0;
    for g in &plan.grouped {
        first.push(n);
        n += g.len();
    }
    let mut done_in: Vec<usize> = vec![0; groups.len()];
    let mut out = Vec::with_capacity(expert.low_actions.len());
    for low in &expert.low_actions {
        let Some(g) = groups.iter().position(|&h| h == low.high_idx) else {
            return Err(bad(format!(
                "a low action of subgoal {} outside the plan",
                low.high_idx
            )));
        };
        let last = plan.grouped[g].len().saturating_sub(1);
        out.push(first[g] + done_in[g].min(last));
        let interaction =
            StepAction::parse(&low.api_action.action).is_some_and(|a| a != StepAction::Navigation);
        if interaction && !plan.grouped[g][0].is(StepAction::Navigation) {
            done_in[g] += 1;
        }
    }
    Ok(out)
}

/// Replay `t` and record the loop's query at the start of every plan step, once more from the
/// middle of every Navigation, and `Stop` after the last action. A trajectory whose expert
/// action the simulator refuses gives none.
pub fn loop_steps(
    sim: &mut Simulator,
    tokens: &mut Tokenizer3d,
    t: &Trajectory,
    plan: &Plan,
    saw: SawFormat,
) -> Result<Vec<LoopStep>> {
    let actions = expert_actions(t)?;
    let steps = step_of_actions(t, plan)?;
    sim.reset_trajectory(t)?;
    let start_horizon = sim.observe()?.pose.horizon_deg;
    let mut memory = tokens.memory()?;
    for f in look_around(sim)? {
        memory.update(&tokens.frame_voxels(&f)?)?;
    }
    while sim.observe()?.pose.horizon_deg < start_horizon {
        sim.step(&Action::LookDown)?;
    }
    let mut out = Vec::new();
    let record = |sim: &Simulator,
                  tokens: &Tokenizer3d,
                  memory: &crate::SceneMemory,
                  done: usize,
                  again: bool| {
        let obs = sim.observe()?;
        Ok::<_, PlannerError>(LoopStep {
            scene: tokens.scene_features(memory),
            description: describe(&obs, &sim.world_state()?, saw),
            done,
            again,
        })
    };
    let mut current: Option<usize> = None;
    for (i, action) in actions.iter().enumerate() {
        let step = steps[i];
        if current != Some(step) {
            out.push(record(sim, tokens, &memory, step, false)?);
            current = Some(step);
        } else {
            // Halfway through a walk: the step is asked again.
            let walk = steps.iter().filter(|&&s| s == step).count();
            let into = steps[..i].iter().filter(|&&s| s == step).count();
            let navigation = plan
                .steps()
                .nth(step)
                .is_some_and(|s| s.is(StepAction::Navigation));
            if navigation && walk >= 4 && into == walk / 2 {
                out.push(record(sim, tokens, &memory, step, true)?);
            }
        }
        // A trajectory the simulator cannot replay would teach steps from the wrong state.
        if sim.step(action)?.failure.is_some() {
            return Ok(Vec::new());
        }
        let frame = sim.observe()?;
        memory.update(&tokens.frame_voxels(&frame)?)?;
    }
    out.push(record(sim, tokens, &memory, plan.steps().count(), false)?);
    Ok(out)
}

/// One frame–language pair: the frame's tokens in camera coordinates (the egocentric query)
/// and its ground-truth "I saw".
#[derive(Clone, Debug, PartialEq)]
pub struct FrameText {
    pub features: Vec<f32>,
    pub description: String,
}

/// Frames for the "I saw" beyond the start (the paper's §3.3 trains on many more frames than
/// one per scene): the look-around frames after the first, then the frame after each of the
/// expert's interactions, where the states the grounded texts name change (an open fridge, an
/// apple in the hand, a sliced loaf). At most `cap`, spread evenly over those; a trajectory the
/// simulator cannot replay gives only its look-around frames.
pub fn interaction_frames(
    sim: &mut Simulator,
    tokens: &mut Tokenizer3d,
    t: &Trajectory,
    saw: SawFormat,
    cap: usize,
) -> Result<Vec<FrameText>> {
    let actions = expert_actions(t)?;
    let interactions: Vec<usize> = (0..actions.len())
        .filter(|&i| actions[i].target().is_some())
        .collect();
    // The states only a replay reaches come first; the look-around fills the rest.
    let take = cap.min(interactions.len());
    let wanted: Vec<usize> = (0..take)
        .map(|j| interactions[j * interactions.len() / take])
        .collect();
    let mut out = Vec::with_capacity(cap);
    sim.reset_trajectory(t)?;
    for (i, action) in actions.iter().enumerate() {
        if sim.step(action)?.failure.is_some() {
            out.clear();
            break;
        }
        if wanted.contains(&i) {
            let obs = sim.observe()?;
            out.push(FrameText {
                features: tokens.frame_features(&obs)?,
                description: describe(&obs, &sim.world_state()?, saw),
            });
        }
    }
    sim.reset_trajectory(t)?;
    let state = sim.world_state()?;
    let looked: Vec<Observation> = look_around(sim)?.into_iter().skip(1).collect();
    let rest = (cap - out.len()).min(looked.len());
    for j in 0..rest {
        let obs = &looked[j * looked.len() / rest];
        out.push(FrameText {
            features: tokens.frame_features(obs)?,
            description: describe(obs, &state, saw),
        });
    }
    Ok(out)
}
