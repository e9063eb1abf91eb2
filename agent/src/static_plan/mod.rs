//! Static high-level planning, as HLP scores it: each episode's whole plan from its start
//! (completed steps fed back, no environment feedback), against the ground truth by exact
//! match and by the task parameters it names. `scene-llm plan` is a thin layer over
//! [`evaluate`].
//!
//! - [`planners`]: the planners, behind [`StaticPlanner`].
//! - [`report`]: the scores and what `plan --json` writes.
//! - [`rewording`]: reworded goals (`--goals`).

pub mod planners;
pub mod report;
pub mod rewording;

use std::collections::{BTreeMap, HashSet};
use std::path::Path;
use std::sync::{Arc, Mutex};

use anyhow::{bail, Context, Result};
use envs::alfred::{ground_truth_plan, read_records, Record, Trajectory};
use envs::Simulator;
use planner::data::inputs::{inputs_of, EpisodeInput};
use planner::goal_parse::GoalParse;
use planner::saw::SawFormat;
use planner::tokens::TokenRecipe;
use rayon::prelude::*;

pub use planners::{ModelStatic, Planned, StaticPlanner, Symbolic};
pub use report::{ChoiceCeiling, HlpReport, WordingReport};
pub use rewording::{read_rewordings, Rewording};

use crate::data::StaticData;
use crate::eval::Selection;
use crate::metrics::{self, PlanJudgement, PlanScores};

/// What one `plan` run covers.
pub struct PlanRun<'a> {
    pub data: &'a Path,
    pub selection: Selection,
    /// Reworded goals: plan only their episodes, under both wordings.
    pub goals: Option<&'a Path>,
    /// Plan from the simulator's "I saw" of the start frame instead of the model's own.
    pub true_description: bool,
}

/// One planned episode.
pub struct EpisodePlan {
    pub task: String,
    pub repeat_idx: usize,
    pub task_type: String,
    /// Planned under a reworded goal.
    pub reworded: bool,
    pub goal: String,
    pub planned: Planned,
    /// The ground-truth plan.
    pub expected: String,
    /// The plan against the ground truth.
    pub judged: PlanJudgement,
    /// The model's goal parser read every parameter (a model with a goal parser only).
    pub parse_right: Option<bool>,
}

/// Every episode of a run, planned.
pub struct Planning {
    pub episodes: Vec<EpisodePlan>,
    /// With `--goals`: their words, and the words the model could not spell.
    pub wording: Option<WordingReport>,
    /// With `--goals`, the headline figures are the reworded goals'.
    pub headline_reworded: bool,
}

/// An episode to plan: the input's index, the annotation, and the reworded goal when planned
/// under it.
type Job = (usize, usize, Option<String>);

/// An episode: its task and annotation.
type EpisodeKey = (String, usize);

/// Plans every chosen episode with `planner`; `on_episode` sees each as it is done (its
/// look-around input with it).
pub fn evaluate(
    planner: &dyn StaticPlanner,
    statics: &StaticData,
    run: &PlanRun<'_>,
    on_episode: &(dyn Fn(&EpisodePlan, &EpisodeInput) + Sync),
) -> Result<Planning> {
    let model = planner.model();
    let (recipe, saw) = model.map_or((TokenRecipe::PAPER, SawFormat::Grounded), |m| {
        (m.card().tokens, m.card().saw)
    });
    let rewordings = run.goals.map(read_rewordings).transpose()?;
    let (records, chosen) = chosen_records(run, rewordings.as_deref())?;
    let sim = Simulator::new(statics.layouts.clone(), statics.constants.clone());
    let inputs = inputs_of(&records, &sim, &statics.constants, recipe, saw)?;
    let descriptions = start_descriptions(planner, &inputs, run.true_description)?;
    let jobs = jobs(&inputs, &chosen, rewordings.as_deref(), run)?;
    let progress = planner::progress::bar(jobs.len(), "episodes planned");
    let done: Mutex<Vec<EpisodePlan>> = Mutex::new(Vec::new());
    jobs.par_iter()
        .try_for_each(|(i, k, reworded)| -> Result<()> {
            let input = &inputs[*i];
            let episode = plan_episode(planner, statics, input, &descriptions[*i], *k, reworded)?;
            progress.suspend(|| on_episode(&episode, input));
            envs::sync::lock(&done).push(episode);
            progress.inc(1);
            Ok(())
        })?;
    progress.finish_and_clear();
    let wording = match &rewordings {
        Some(all) => Some(wording(model, all, &inputs)?),
        None => None,
    };
    let mut episodes = envs::sync::into_inner(done);
    episodes.sort_by(|a, b| {
        (&a.task, a.repeat_idx, a.reworded).cmp(&(&b.task, b.repeat_idx, b.reworded))
    });
    Ok(Planning {
        episodes,
        wording,
        headline_reworded: rewordings.is_some(),
    })
}

/// The records of the chosen episodes' trajectories (only those with reworded goals under
/// `--goals`), and the chosen (task, annotation) pairs, chosen as `eval` chooses them.
fn chosen_records(
    run: &PlanRun<'_>,
    rewordings: Option<&[Rewording]>,
) -> Result<(Vec<Record>, HashSet<EpisodeKey>)> {
    let data = run.data;
    let mut records = read_records(data).with_context(|| format!("reading {}", data.display()))?;
    if let Some(r) = rewordings {
        let wanted: HashSet<&str> = r.iter().map(|w| w.task.as_str()).collect();
        let mut kept = Vec::new();
        for record in records {
            if wanted.contains(record.parse()?.task.as_str()) {
                kept.push(record);
            }
        }
        records = kept;
    }
    let trajectories = records
        .iter()
        .map(|r| r.parse().map(Arc::new))
        .collect::<envs::Result<Vec<Arc<Trajectory>>>>()?;
    let chosen: HashSet<EpisodeKey> = run
        .selection
        .select(envs::alfred::episodes(&trajectories, None))
        .iter()
        .map(|e| (e.trajectory.task.clone(), e.repeat_idx))
        .collect();
    anyhow::ensure!(
        !chosen.is_empty(),
        "no episodes to plan: {}{} selects none",
        data.display(),
        run.selection.flags()
    );
    let records = records
        .into_iter()
        .zip(&trajectories)
        .filter(|(_, t)| {
            (0..t.turk_annotations.anns.len().max(1)).any(|k| chosen.contains(&(t.task.clone(), k)))
        })
        .map(|(r, _)| r)
        .collect();
    Ok((records, chosen))
}

/// The start frame's "I saw": the model's own, as in the loop, or the ground truth's (an
/// upper bound: grounded texts name where the task's objects are).
fn start_descriptions(
    planner: &dyn StaticPlanner,
    inputs: &[EpisodeInput],
    true_description: bool,
) -> Result<Vec<String>> {
    match planner.model() {
        Some(m) if !true_description => {
            let progress = planner::progress::bar(inputs.len(), "start frames described");
            let out = inputs
                .par_iter()
                .map(|e| {
                    progress.inc(1);
                    Ok(m.describe(&e.frames[0].0)?)
                })
                .collect::<Result<Vec<_>>>()?;
            progress.finish_and_clear();
            Ok(out)
        }
        _ => Ok(inputs.iter().map(|e| e.description.clone()).collect()),
    }
}

/// Every chosen episode, or with reworded goals each reworded one twice: under its original
/// words and under the rewording.
fn jobs(
    inputs: &[EpisodeInput],
    chosen: &HashSet<EpisodeKey>,
    rewordings: Option<&[Rewording]>,
    run: &PlanRun<'_>,
) -> Result<Vec<Job>> {
    let Some(all) = rewordings else {
        return Ok(inputs
            .iter()
            .enumerate()
            .flat_map(|(i, e)| {
                (0..e.trajectory.turk_annotations.anns.len()).map(move |k| (i, k, None))
            })
            .filter(|(i, k, _)| chosen.contains(&(inputs[*i].trajectory.task.clone(), *k)))
            .collect());
    };
    let goals = run
        .goals
        .map_or_else(String::new, |g| g.display().to_string());
    let index: BTreeMap<&str, usize> = inputs
        .iter()
        .enumerate()
        .map(|(i, e)| (e.trajectory.task.as_str(), i))
        .collect();
    let everything = run.selection == Selection::default();
    let mut out = Vec::new();
    for w in all {
        if !everything && !chosen.contains(&(w.task.clone(), w.repeat_idx)) {
            continue;
        }
        let Some(&i) = index.get(w.task.as_str()) else {
            bail!("{goals}: task {} is not in {}", w.task, run.data.display());
        };
        let anns = inputs[i].trajectory.turk_annotations.anns.len();
        anyhow::ensure!(
            w.repeat_idx < anns,
            "{goals}: {} has {anns} annotations, not repeat_idx {}",
            w.task,
            w.repeat_idx
        );
        out.push((i, w.repeat_idx, None));
        out.push((i, w.repeat_idx, Some(w.paraphrase.clone())));
    }
    Ok(out)
}

/// One episode planned and scored.
fn plan_episode(
    planner: &dyn StaticPlanner,
    statics: &StaticData,
    input: &EpisodeInput,
    description: &str,
    k: usize,
    reworded: &Option<String>,
) -> Result<EpisodePlan> {
    let t = &input.trajectory;
    let goal = reworded
        .as_deref()
        .unwrap_or(&t.turk_annotations.anns[k].task_desc)
        .to_string();
    let expected = ground_truth_plan(t, &statics.constants)?.to_plan_string();
    let planned = planner.plan(input, description, &goal)?;
    let text = planned.steps.join(", ");
    let task_type = t.task_type.clone().unwrap_or_default();
    let judged = PlanJudgement::of(&text, &text, &expected, t);
    let parse_right = match (planner.model(), &t.pddl_params) {
        (Some(m), Some(p)) => m
            .parse_goal(&goal)?
            .map(|parse| parse == GoalParse::from_params(&task_type, p)),
        _ => None,
    };
    Ok(EpisodePlan {
        task: t.task.clone(),
        repeat_idx: k,
        task_type,
        reworded: reworded.is_some(),
        goal,
        planned,
        expected,
        judged,
        parse_right,
    })
}

/// The reworded goals' words, and those the model could not spell, beside the originals'.
fn wording(
    model: Option<&crate::planning::SceneLlm>,
    all: &[Rewording],
    inputs: &[EpisodeInput],
) -> Result<WordingReport> {
    let mut report = WordingReport::default();
    for w in all {
        // Only the episodes planned (the selection may leave some out).
        let Some(t) = inputs
            .iter()
            .find(|e| e.trajectory.task == w.task)
            .map(|e| &e.trajectory)
        else {
            continue;
        };
        report.words += planner::vocab::words(&w.paraphrase).len();
        if let Some(m) = model {
            report.unknown_words += m.unknown_words(&w.paraphrase)?;
            if let Some(a) = t.turk_annotations.anns.get(w.repeat_idx) {
                report.unknown_words_original += m.unknown_words(&a.task_desc)?;
            }
        }
    }
    Ok(report)
}

impl Planning {
    /// The scores of the headline episodes (the reworded ones under `--goals`), overall and by
    /// task type, the original wording's beside them, the goal parser's accuracy and the
    /// symbolic planner's ceiling. The fields that say how the run was made are the caller's.
    pub fn report(&self, planner: &str) -> HlpReport {
        let headline: Vec<&EpisodePlan> = self
            .episodes
            .iter()
            .filter(|e| e.reworded == self.headline_reworded)
            .collect();
        let judged = |e: &&EpisodePlan| e.judged;
        let overall = PlanScores::of(&headline, judged);
        let parses: Vec<bool> = headline.iter().filter_map(|e| e.parse_right).collect();
        let ceilings: Vec<ChoiceCeiling> = self
            .episodes
            .iter()
            .filter_map(|e| e.planned.ceiling.clone())
            .collect();
        let wording = self.wording.clone().map(|mut w| {
            let original: Vec<&EpisodePlan> =
                self.episodes.iter().filter(|e| !e.reworded).collect();
            w.original = PlanScores::of(&original, judged);
            w
        });
        HlpReport {
            command: "plan".into(),
            episodes: overall.episodes,
            hlp_accuracy: overall.hlp_accuracy,
            parameters_accuracy: overall.parameters_accuracy,
            by_task_type: metrics::by_task_type(
                &headline,
                |e| &e.task_type,
                |group| PlanScores::of(group, |e| e.judged),
            ),
            planner: planner.to_string(),
            checkpoint: None,
            beam: 1,
            true_description: false,
            goal_constraint: false,
            goal_parser_from: None,
            seen_places: false,
            wording,
            choices: (!ceilings.is_empty()).then(|| ChoiceCeiling::mean(&ceilings)),
            goal_parse_accuracy: (!parses.is_empty())
                .then(|| parses.iter().filter(|&&r| r).count() as f64 / parses.len() as f64),
        }
    }

    /// How many headline episodes planned exactly the ground truth.
    pub fn hits(&self) -> usize {
        self.episodes
            .iter()
            .filter(|e| e.reworded == self.headline_reworded && e.judged.exact)
            .count()
    }
}
