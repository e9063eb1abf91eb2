//! Pairs made by replaying the expert along every train trajectory: the loop's own queries
//! ([`crate::loop_data::loop_steps`]) and the frames after the expert's interactions
//! ([`crate::loop_data::interaction_frames`]), each cached in the run's folder.

use envs::alfred::{ground_truth_plan, read_records, Constants, Trajectory};
use envs::Simulator;
use rayon::prelude::*;

use super::{cache, frame_pair, PlanningPair, Source};
use crate::error::Result;
use crate::tokens::Tokenizer3d;

/// The task type of the loop's queries.
pub const LOOP_PAIR: &str = "loop";

/// One trajectory's pairs, each with its feature block.
type PerTrajectory = Vec<(PlanningPair, Vec<f32>)>;

/// Pairs made by replaying every trajectory of `source` (`per_record` gives each one's pairs
/// and their feature blocks), cached in its folder as NAME.jsonl and NAME.safetensors under
/// its cache key. Feature indices count from 0 in the returned blocks.
fn replayed_pairs(
    source: &Source<'_>,
    sim: &Simulator,
    name: &str,
    what: &str,
    per_record: impl Fn(&mut Simulator, &mut Tokenizer3d, &Trajectory) -> Result<PerTrajectory> + Sync,
) -> Result<cache::Pairs> {
    let (pairs_path, features_path) = (
        source.out.join(format!("{name}.jsonl")),
        source.out.join(format!("{name}.safetensors")),
    );
    let tokens = crate::tokens::bundled(source.tokens)?;
    let dim = tokens.feature_dim();
    let key = source.cache_key()?;
    if let Some(cached) = cache::read_cached(&pairs_path, &features_path, &key, dim)? {
        return Ok(cached);
    }
    let records = super::inputs::select(read_records(source.data)?, source.limit, source.sample)?;
    let progress = crate::progress::bar(records.len(), what);
    let per: Vec<Result<PerTrajectory>> = records
        .par_iter()
        .map_init(
            || (sim.clone(), tokens.clone()),
            |(sim, tokens), r| {
                let out = per_record(sim, tokens, &r.parse()?);
                progress.inc(1);
                out
            },
        )
        .collect();
    progress.finish_and_clear();
    let mut pairs = Vec::new();
    let mut blocks = Vec::new();
    for r in per {
        for (mut p, f) in r? {
            p.features = Some(blocks.len());
            blocks.push(f);
            pairs.push(p);
        }
    }
    cache::write_cached(&pairs_path, &features_path, &key, &pairs, &blocks, dim)?;
    Ok((pairs, blocks))
}

/// The loop's queries along every expert trajectory, at most `per_trajectory` of them (spread
/// over its plan), each under one of its annotations in turn.
pub fn loop_pairs(
    source: &Source<'_>,
    sim: &Simulator,
    constants: &Constants,
    per_trajectory: usize,
) -> Result<cache::Pairs> {
    let words = crate::step_classes::step_words(constants);
    replayed_pairs(
        source,
        sim,
        &format!("loop-{}-{per_trajectory}", source.saw.name()),
        "trajectories replayed for the loop's queries",
        |sim, tokens, t| {
            let plan = ground_truth_plan(t, constants)?;
            let spoken: Vec<String> = plan.steps().map(|s| words.speak(&s.to_string())).collect();
            let all = crate::loop_data::loop_steps(sim, tokens, t, &plan, source.saw)?;
            let keep = per_trajectory.min(all.len());
            let anns = &t.turk_annotations.anns;
            Ok((0..keep)
                .filter_map(|j| {
                    let step = &all[j * all.len() / keep.max(1)];
                    let ann = anns.get(j % anns.len().max(1))?;
                    let answer = spoken.get(step.done).map_or("Stop", String::as_str);
                    Some((
                        PlanningPair {
                            task: t.task.clone(),
                            repeat_idx: j % anns.len(),
                            task_type: LOOP_PAIR.to_string(),
                            prompt: crate::prompt::planning_query(
                                &step.description,
                                &ann.task_desc,
                                &spoken[..step.done.min(spoken.len())],
                            )
                            .after,
                            answer: format!("{answer}{}", crate::prompt::STEP_END),
                            follow: Vec::new(),
                            features: None,
                            goal: None,
                        },
                        step.scene.clone(),
                    ))
                })
                .collect())
        },
    )
}

/// `per_trajectory` more frame–language pairs per train trajectory: the frames after the
/// expert's interactions, then more look-around frames.
pub fn more_frame_pairs(
    source: &Source<'_>,
    sim: &Simulator,
    per_trajectory: usize,
) -> Result<cache::Pairs> {
    replayed_pairs(
        source,
        sim,
        &format!("frames-{}-{per_trajectory}", source.saw.name()),
        "trajectories replayed for frames",
        |sim, tokens, t| {
            let frames =
                crate::loop_data::interaction_frames(sim, tokens, t, source.saw, per_trajectory)?;
            Ok(frames
                .into_iter()
                .map(|f| (frame_pair(&t.task, 0, &f.description), f.features))
                .collect())
        },
    )
}
