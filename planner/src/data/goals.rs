//! Goal-token blocks for training: each planning sequence's goal moved out of its prompt words
//! into the frozen encoder's token states, and the goal parser's sentence written into the
//! prompts that read one.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use envs::alfred::read_records;
use rayon::prelude::*;

use super::{cache, PlanningPair, FRAME_PAIR};
use crate::error::{PlannerError, Result};
use crate::goal_parse::{GoalParse, GoalParser, Pooling};
use crate::text_encoder::{TextEncoder, GOAL_DIM};

/// Move each planning sequence's goal out of its prompt words into a goal-token block:
/// `pairs[i].goal` indexes the returned blocks (one per distinct goal text). The blocks are
/// cached in `out` (`goals.json` lists the texts, `goals.safetensors` holds their states).
/// Each block comes with the parameters of the first trajectory that has its text.
pub fn goal_blocks(
    pairs: &mut [PlanningPair],
    data: &Path,
    out: &Path,
) -> Result<(Vec<Vec<f32>>, Vec<GoalParse>)> {
    let goal_of = annotated_goals(data)?;
    let mut targets: Vec<GoalParse> = Vec::new();
    let mut texts: Vec<String> = Vec::new();
    let mut index: BTreeMap<String, usize> = BTreeMap::new();
    for p in pairs.iter_mut().filter(|p| p.task_type != FRAME_PAIR) {
        let (goal, target) = goal_of
            .get(&(p.task.clone(), p.repeat_idx))
            .ok_or_else(|| {
                PlannerError::data(
                    data,
                    format!(
                    "no annotation {} of {} for a cached planning pair (was OUT made from other \
                     data?)",
                    p.repeat_idx, p.task
                ),
                )
            })?;
        let stripped = crate::prompt::without_task(&p.prompt, goal);
        if stripped == p.prompt {
            return Err(PlannerError::Invalid(format!(
                "the planning prompt of {}#{} does not hold its goal {goal:?}",
                p.task, p.repeat_idx
            )));
        }
        p.prompt = stripped;
        let next = texts.len();
        let i = *index.entry(goal.clone()).or_insert(next);
        if i == next {
            texts.push(goal.clone());
            targets.push(target.clone());
        }
        p.goal = Some(i);
    }
    Ok((encoded(&texts, out)?, targets))
}

/// Every (task, annotation) of a records file: its goal text and the task's parameters.
fn annotated_goals(data: &Path) -> Result<HashMap<(String, usize), (String, GoalParse)>> {
    let mut goal_of = HashMap::new();
    for record in read_records(data)? {
        let t = record.parse()?;
        let params = t.pddl_params.clone().unwrap_or_default();
        let target = GoalParse::from_params(t.task_type.as_deref().unwrap_or(""), &params);
        for (k, a) in t.turk_annotations.anns.iter().enumerate() {
            goal_of.insert((t.task.clone(), k), (a.task_desc.clone(), target.clone()));
        }
    }
    Ok(goal_of)
}

/// The encoder's token states of every text, from `out`'s cache when it holds these texts.
fn encoded(texts: &[String], out: &Path) -> Result<Vec<Vec<f32>>> {
    let (texts_path, states_path) = (out.join("goals.json"), out.join("goals.safetensors"));
    if texts_path.exists() && states_path.exists() {
        let text = std::fs::read_to_string(&texts_path).map_err(PlannerError::io(&texts_path))?;
        let cached: Vec<String> =
            serde_json::from_str(&text).map_err(|e| PlannerError::data(&texts_path, e))?;
        if cached == texts {
            return cache::load_features(&states_path, GOAL_DIM);
        }
    }
    let encoder = TextEncoder::load(&envs::bundled::ENCODER.require()?)?;
    if encoder.dim() != GOAL_DIM {
        return Err(PlannerError::Invalid(format!(
            "the goal encoder is {} wide, not {GOAL_DIM}",
            encoder.dim()
        )));
    }
    let progress = crate::progress::bar(texts.len(), "goals encoded");
    let blocks = texts
        .par_iter()
        .map(|t| {
            progress.inc(1);
            encoder.token_states(t)
        })
        .collect::<Result<Vec<_>>>()?;
    progress.finish_and_clear();
    cache::save_features(&states_path, &blocks, GOAL_DIM)?;
    let list = serde_json::to_string(texts).map_err(|e| PlannerError::data(&texts_path, e))?;
    envs::files::write_atomic(&texts_path, list.as_bytes())
        .map_err(PlannerError::write(&texts_path))?;
    Ok(blocks)
}

/// Writes the goal parser's sentence into every planning prompt that reads a goal block: the
/// parser of `out` when a resumed run has one, else `init`'s (the decoder being continued was
/// trained on its sentences), else one fitted on the blocks; saved in `out`.
pub fn add_goal_lines(
    pairs: &mut [PlanningPair],
    blocks: &[Vec<f32>],
    targets: &[GoalParse],
    out: &Path,
    resumed: bool,
    init: Option<&Path>,
) -> Result<()> {
    let parser = if resumed && GoalParser::exists(out) {
        GoalParser::load(out)?
    } else if let Some(init) = init.filter(|i| GoalParser::exists(i)) {
        let parser = GoalParser::load(init)?;
        parser.save(out)?;
        parser
    } else {
        let parser = fit_parser(blocks, targets)?;
        parser.save(out)?;
        parser
    };
    let sentences = blocks
        .iter()
        .map(|b| Ok(parser.parse(b)?.sentence()))
        .collect::<Result<Vec<String>>>()?;
    for p in pairs.iter_mut() {
        if let Some(g) = p.goal {
            let s = sentences.get(g).ok_or_else(|| {
                PlannerError::Invalid(format!(
                    "goal block {g} of {}#{} is missing",
                    p.task, p.repeat_idx
                ))
            })?;
            p.prompt = crate::prompt::with_goal_line(&p.prompt, s);
        }
    }
    Ok(())
}

/// A goal parser fitted on the blocks, its held-out accuracy said on stderr.
fn fit_parser(blocks: &[Vec<f32>], targets: &[GoalParse]) -> Result<GoalParser> {
    let (parser, report) = GoalParser::fit(blocks, GOAL_DIM, targets, Pooling::Attention)?;
    let heads: Vec<String> = report
        .per_head
        .iter()
        .map(|(h, a)| format!("{h} {:.2}%", 100.0 * a))
        .collect();
    if report.held_out > 0 {
        eprintln!(
            "goal parser: {:.2}% of {} held-out goals parsed whole ({})",
            100.0 * report.all_right,
            report.held_out,
            heads.join(", ")
        );
    }
    Ok(parser)
}
