//! `scene-llm plan`: static HLP of a planner over the chosen episodes
//! (`agent::static_plan`), printed and written as JSON.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use planner::data::inputs::EpisodeInput;

use agent::planning::SceneLlm;
use agent::static_plan::{self, EpisodePlan, ModelStatic, PlanRun, StaticPlanner, Symbolic};

use super::ChooseArgs;

/// Which planner `scene-llm plan` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PlannerKind {
    /// The trained model reading the look-around's 3D tokens, with grammar-constrained decoding.
    SceneLlm,
    /// The same model without 3D tokens (the paper's ablation).
    TextOnly,
    /// Templates over the task parameters and the true initial scene: the ceiling.
    Symbolic,
}

/// `scene-llm plan`.
#[derive(clap::Args)]
pub struct PlanArgs {
    /// Episodes (default: the bundled valid_seen).
    #[arg(long)]
    data: Option<PathBuf>,
    /// Who plans.
    #[arg(long, value_enum, default_value = "scene-llm")]
    planner: PlannerKind,
    /// A checkpoint folder written by `scene-llm train` (default: the bundled data/model).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Keep decoding to the goal parser of this checkpoint (e.g. the bundled data/model), for a
    /// checkpoint trained without one; its prompts are unchanged (recorded in the report).
    #[arg(long)]
    goal_parser_from: Option<PathBuf>,
    #[command(flatten)]
    choose: ChooseArgs,
    /// Write the scores as JSON here (overall and by task type).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Print every predicted plan beside the expected one.
    #[arg(long)]
    verbose: bool,
    /// Reworded goals (JSON lines of task, repeat_idx, paraphrase, e.g.
    /// data/paraphrases/valid_seen.jsonl): plan only their episodes, under the reworded and
    /// the original words, and report both.
    #[arg(long)]
    goals: Option<PathBuf>,
    /// Beams of the model's search for the most probable plan (1: greedy).
    #[arg(long, default_value_t = 1)]
    beam: usize,
    /// Plan from the simulator's "I saw" of the start frame (an upper bound) instead of
    /// the model's own, which the agent loop reads.
    #[arg(long)]
    true_description: bool,
    /// Let the decoder choose any valid step, even one that leaves the goal parser's
    /// reading (as `eval --no-goal-constraint`).
    #[arg(long)]
    no_goal_constraint: bool,
    /// Keep the model's place before each pickup even where the look-around showed the
    /// object resting elsewhere (as `eval --no-seen-places`).
    #[arg(long)]
    no_seen_places: bool,
}

impl PlanArgs {
    pub fn run(self, data_dir: Option<&Path>) -> Result<()> {
        let (statics, data) = super::statics_and_episodes(data_dir, self.data.clone())?;
        self.check()?;
        if let Some(j) = &self.json {
            agent::files::check_output_file(j, "--json")?;
        }
        let model = match self.planner {
            PlannerKind::Symbolic => None,
            _ => {
                let reader = super::borrowed_goal_reader(self.goal_parser_from.as_deref())?;
                let dir = agent::data::checkpoint_or_bundled(self.checkpoint.as_deref())?;
                let mut m = SceneLlm::load(&dir, &statics.constants)?;
                if let Some(r) = reader {
                    m.borrow_goal_reader(r)
                        .with_context(|| format!("--goal-parser-from with {}", dir.display()))?;
                }
                m.set_keep_to_goal(!self.no_goal_constraint);
                Some((m, std::fs::canonicalize(&dir)?.display().to_string()))
            }
        };
        let planner: Box<dyn StaticPlanner + '_> = match &model {
            Some((m, _)) => Box::new(ModelStatic {
                model: m,
                text_only: self.planner == PlannerKind::TextOnly,
                beam: self.beam,
                seen_places: !self.no_seen_places,
            }),
            None => Box::new(Symbolic {
                constants: &statics.constants,
            }),
        };
        let run = PlanRun {
            data: &data,
            selection: self.choose.selection(),
            goals: self.goals.as_deref(),
            true_description: self.true_description,
        };
        let verbose = |e: &EpisodePlan, input: &EpisodeInput| {
            if self.verbose {
                print_episode(planner.as_ref(), e, input);
            }
        };
        let planning = static_plan::evaluate(planner.as_ref(), &statics, &run, &verbose)?;
        let mut report = planning.report(planner.name());
        report.checkpoint = model.as_ref().map(|(_, dir)| dir.clone());
        report.beam = self.beam;
        report.true_description = self.true_description;
        report.goal_constraint = model.as_ref().is_some_and(|(m, _)| m.keeps_to_goal());
        report.goal_parser_from = self
            .goal_parser_from
            .as_deref()
            .map(std::fs::canonicalize)
            .transpose()?
            .map(|p| p.display().to_string());
        report.seen_places = !self.no_seen_places && self.planner == PlannerKind::SceneLlm;
        report.print(planning.hits());
        if let Some(path) = &self.json {
            agent::files::write_atomic(
                path,
                (serde_json::to_string_pretty(&report)? + "\n").as_bytes(),
            )?;
        }
        Ok(())
    }

    /// The symbolic planner reads the goal's parameters: it has no beams, no "I saw" and no
    /// checkpoint, so these would be ignored.
    fn check(&self) -> Result<()> {
        anyhow::ensure!(self.beam >= 1, "--beam must be at least 1");
        if self.planner != PlannerKind::Symbolic {
            return Ok(());
        }
        for (given, flag) in [
            (self.beam > 1, "--beam"),
            (self.true_description, "--true-description"),
            (self.checkpoint.is_some(), "--checkpoint"),
            (self.no_goal_constraint, "--no-goal-constraint"),
            (self.no_seen_places, "--no-seen-places"),
            (self.goal_parser_from.is_some(), "--goal-parser-from"),
        ] {
            anyhow::ensure!(
                !given,
                "{flag} does not apply to --planner symbolic (it plans from the goal's \
                 parameters, with no model)"
            );
        }
        Ok(())
    }
}

/// `--verbose`: the plan beside the expected one, the goal parse, where the look-around showed
/// each picked-up class resting, and the symbolic planner's first steps over every choice.
fn print_episode(planner: &dyn StaticPlanner, e: &EpisodePlan, input: &EpisodeInput) {
    let done = &e.planned.steps;
    println!(
        "{} {}#{}: {}\n  predicted: {}\n  expected:  {}",
        if e.judged.exact { "OK  " } else { "MISS" },
        e.task,
        e.repeat_idx,
        e.goal,
        done.join(", "),
        e.expected
    );
    if let Some(Ok(Some(p))) = planner.model().map(|m| m.parse_goal(&e.goal)) {
        println!("  goal parse: {}", p.sentence());
    }
    let mut picked: Vec<String> = done
        .iter()
        .filter_map(|s| envs::alfred::PlanStep::parse(s))
        .filter(|s| s.is(envs::alfred::StepAction::PickupObject))
        .map(|s| s.object)
        .collect();
    picked.dedup();
    for class in picked {
        let on: Vec<String> = input
            .supports
            .of_class(&class)
            .iter()
            .map(|(s, n)| format!("{} ×{n}", s.to_lowercase()))
            .collect();
        if !on.is_empty() {
            println!("  seen resting: {class} on {}", on.join(", "));
        }
    }
    if let Some(c) = e
        .planned
        .ceiling
        .as_ref()
        .filter(|_| !e.planned.first_steps.is_empty())
    {
        let counts: Vec<String> = e
            .planned
            .first_steps
            .iter()
            .map(|(s, n)| format!("{s} ×{n}"))
            .collect();
        println!(
            "  first step over every choice: {}; the most frequent plan's share {:.3}{}",
            counts.join(", "),
            c.best_guess_expected,
            if c.any_matches > 0.0 {
                ""
            } else {
                " (no choice gives the ground truth)"
            }
        );
    }
}
