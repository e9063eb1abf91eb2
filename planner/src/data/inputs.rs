//! What static planning and training start from, per trajectory: the expert's start state
//! looked around (scene tokens, two frames with their "I saw", the classes shown and what each
//! rests on).

use std::collections::BTreeSet;
use std::path::Path;

use envs::alfred::{read_records, Constants, Record, Trajectory};
use envs::Simulator;
use rayon::prelude::*;

use crate::error::Result;
use crate::saw::{describe, SawFormat};
use crate::supports::Supports;
use crate::tokens::TokenRecipe;

/// One trajectory's start, looked around.
pub struct EpisodeInput {
    pub trajectory: Trajectory,
    /// The initial frame's "I saw" text.
    pub description: String,
    /// The true initial state (for the symbolic planner only).
    pub state: envs::WorldState,
    /// Scene tokens of the look-around at the start.
    pub scene: Vec<f32>,
    /// Frame tokens (camera coordinates) and descriptions of two look-around frames.
    pub frames: Vec<(Vec<f32>, String)>,
    /// The object classes the look-around showed.
    pub seen: BTreeSet<String>,
    /// What the look-around showed each object resting on.
    pub supports: Supports,
}

/// [`inputs_of`] the trajectories of a records file [`select`] keeps.
pub fn episode_inputs(
    records_path: &Path,
    sim: &Simulator,
    constants: &Constants,
    limit: Option<usize>,
    sample: Option<(usize, u64)>,
    recipe: TokenRecipe,
    saw: SawFormat,
) -> Result<Vec<EpisodeInput>> {
    let records = select(read_records(records_path)?, limit, sample)?;
    inputs_of(&records, sim, constants, recipe, saw)
}

/// The first `limit` records, then `sample`'s N of them stratified by task type (the draw
/// `eval --sample` makes of episodes, here of trajectories, hashed by task name).
pub fn select(
    mut records: Vec<Record>,
    limit: Option<usize>,
    sample: Option<(usize, u64)>,
) -> Result<Vec<Record>> {
    if let Some(n) = limit {
        records.truncate(n);
    }
    let Some((n, seed)) = sample else {
        return Ok(records);
    };
    let names = records
        .iter()
        .map(|r| {
            let t = r.parse()?;
            Ok((t.task_type.clone().unwrap_or_default(), t.task.clone()))
        })
        .collect::<Result<Vec<(String, String)>>>()?;
    let keep = envs::alfred::sample::stratified(
        &names,
        n,
        seed,
        |(kind, _)| kind.clone(),
        |(_, task)| task.as_bytes().to_vec(),
    );
    Ok(records
        .into_iter()
        .zip(keep)
        .filter(|(_, k)| *k)
        .map(|(r, _)| r)
        .collect())
}

/// Every record's start looked around, in parallel (each worker its own clone of `sim`).
pub fn inputs_of(
    records: &[Record],
    sim: &Simulator,
    constants: &Constants,
    recipe: TokenRecipe,
    saw: SawFormat,
) -> Result<Vec<EpisodeInput>> {
    let tokens = crate::tokens::bundled(recipe)?;
    let places = crate::step_classes::places(constants);
    let progress = crate::progress::bar(records.len(), "trajectories looked around");
    let out: Vec<Result<EpisodeInput>> = records
        .par_iter()
        .enumerate()
        .map_init(
            || (sim.clone(), tokens.clone()),
            |(sim, tokens), (i, r)| {
                let input = look_around(sim, tokens, &places, r.parse()?, i, saw);
                progress.inc(1);
                input
            },
        )
        .collect();
    progress.finish_and_clear();
    out.into_iter().collect()
}

/// The `i`-th trajectory's start: the look-around's memory, classes and supports, and two of
/// its frames (the start and one other, varied by `i`).
fn look_around(
    sim: &mut Simulator,
    tokens: &mut crate::tokens::Tokenizer3d,
    places: &crate::supports::Places,
    t: Trajectory,
    i: usize,
    saw: SawFormat,
) -> Result<EpisodeInput> {
    sim.reset_trajectory(&t)?;
    let state = envs::Env::world_state(sim)?;
    let frames = crate::loop_data::look_around(sim)?;
    let mut memory = tokens.memory()?;
    let mut seen = BTreeSet::new();
    let mut supports = Supports::default();
    for f in &frames {
        memory.update(&tokens.frame_voxels(f)?)?;
        seen.extend(f.visible_classes());
        supports.frame(f, places);
    }
    // A look-around changes nothing: every frame shows the start state.
    let description = describe(&frames[0], &state, saw);
    let other = 1 + i % (frames.len() - 1);
    let frame_pairs = [0, other]
        .iter()
        .map(|&k| {
            Ok((
                tokens.frame_features(&frames[k])?,
                describe(&frames[k], &state, saw),
            ))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(EpisodeInput {
        scene: tokens.scene_features(&memory),
        trajectory: t,
        description,
        state,
        frames: frame_pairs,
        seen,
        supports,
    })
}
