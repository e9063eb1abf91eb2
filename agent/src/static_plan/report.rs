//! What `scene-llm plan` reports: static HLP and parameters accuracy overall and by task type,
//! the reworded goals' side, and the symbolic planner's ceiling over instance choices.

use std::collections::BTreeMap;

use envs::alfred::plans_match;
use serde::{Deserialize, Serialize};

use crate::metrics::PlanScores;

#[derive(Serialize, Deserialize)]
pub struct HlpReport {
    /// `plan` (static scores).
    pub command: String,
    pub episodes: usize,
    pub hlp_accuracy: f64,
    pub parameters_accuracy: f64,
    pub by_task_type: BTreeMap<String, PlanScores>,
    /// `scene-llm`, `text-only` or `symbolic`.
    pub planner: String,
    /// The model's checkpoint folder, canonical.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<String>,
    /// Beams of the plan search (1: greedy).
    #[serde(default)]
    pub beam: usize,
    /// Planned from the simulator's "I saw" instead of the model's own.
    #[serde(default)]
    pub true_description: bool,
    /// Decoded only steps that keep to the goal parser's reading (files from before it
    /// existed: no).
    #[serde(default)]
    pub goal_constraint: bool,
    /// The checkpoint whose goal parser decoding kept to (`--goal-parser-from`), canonical.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_parser_from: Option<String>,
    /// Sent each pickup's Navigation where the look-around showed the object (files from
    /// before it existed: no).
    #[serde(default)]
    pub seen_places: bool,
    /// With `--goals`: the same episodes under their original words, and the unknown words.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wording: Option<WordingReport>,
    /// The symbolic planner over every instance choice (symbolic only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub choices: Option<ChoiceCeiling>,
    /// Share of goals whose every parameter the model's goal parser reads right (a model
    /// trained with `--goal-parse` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_parse_accuracy: Option<f64>,
}

/// The reworded goals' side of a `plan --goals` report.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct WordingReport {
    /// The same episodes under the annotation's own words.
    pub original: PlanScores,
    /// Words of the reworded goals the tokenizer could not spell (`<unk>`), and of the originals.
    pub unknown_words: usize,
    pub unknown_words_original: usize,
    pub words: usize,
}

/// How far the generator's instance choices bound exact match: over every combination of
/// instances the templates allow, per episode, averaged over the episodes.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct ChoiceCeiling {
    /// Some choice gives the ground-truth plan (what the templates can express).
    pub any_matches: f64,
    /// The share of choices that give it: the expected HLP if the planner guessed uniformly.
    pub uniform_choice: f64,
    /// The plan most choices give is the ground truth.
    pub most_frequent_matches: f64,
    /// The most frequent plan's share of the choices: what the best guess can expect when the
    /// generator chose uniformly (its actual choices, measured on train, are near uniform).
    pub best_guess_expected: f64,
    /// The same over the episodes where some choice gives the ground truth (where the templates
    /// are not what limits).
    pub best_guess_expected_expressible: f64,
}

impl ChoiceCeiling {
    /// One episode's figures from the plans of every choice.
    pub fn of_episode(plans: &[String], truth: &str) -> ChoiceCeiling {
        if plans.is_empty() {
            return ChoiceCeiling::default();
        }
        let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
        for p in plans {
            *counts.entry(p).or_default() += 1;
        }
        let n = plans.len() as f64;
        let hits = plans.iter().filter(|p| plans_match(p, truth)).count();
        // Ties go to the first most frequent plan in plan order: deterministic.
        let top = counts.values().copied().max().unwrap_or(0);
        let first_top = plans.iter().find(|p| counts[p.as_str()] == top);
        ChoiceCeiling {
            any_matches: f64::from(u8::from(hits > 0)),
            uniform_choice: hits as f64 / n,
            most_frequent_matches: f64::from(u8::from(
                first_top.is_some_and(|p| plans_match(p, truth)),
            )),
            best_guess_expected: top as f64 / n,
            best_guess_expected_expressible: if hits > 0 { top as f64 / n } else { 0.0 },
        }
    }

    pub fn mean(all: &[ChoiceCeiling]) -> ChoiceCeiling {
        let n = all.len().max(1) as f64;
        let sum = |f: fn(&ChoiceCeiling) -> f64| all.iter().map(f).sum::<f64>() / n;
        ChoiceCeiling {
            any_matches: sum(|c| c.any_matches),
            uniform_choice: sum(|c| c.uniform_choice),
            most_frequent_matches: sum(|c| c.most_frequent_matches),
            best_guess_expected: sum(|c| c.best_guess_expected),
            best_guess_expected_expressible: all
                .iter()
                .map(|c| c.best_guess_expected_expressible)
                .sum::<f64>()
                / all.iter().map(|c| c.any_matches).sum::<f64>().max(1.0),
        }
    }
}

impl HlpReport {
    /// The report on the terminal: the headline, the goal parser, each task type, the
    /// reworded goals and the choice ceiling where they are.
    pub fn print(&self, hits: usize) {
        println!(
            "static HLP: {hits}/{} = {:.2}%; parameters named: {:.2}%",
            self.episodes,
            100.0 * self.hlp_accuracy,
            100.0 * self.parameters_accuracy
        );
        if let Some(a) = self.goal_parse_accuracy {
            println!(
                "  the goal parser reads every parameter of {:.2}% of the goals",
                100.0 * a
            );
        }
        for (tt, s) in &self.by_task_type {
            println!(
                "  {tt}: HLP {:.2}%, parameters {:.2}% of {}",
                100.0 * s.hlp_accuracy,
                100.0 * s.parameters_accuracy,
                s.episodes
            );
        }
        if let Some(w) = &self.wording {
            println!(
                "  (reworded goals) the same {} episodes in their original words: HLP {:.2}%, \
                 parameters {:.2}%; unknown words {} of {} reworded ({} in the originals)",
                w.original.episodes,
                100.0 * w.original.hlp_accuracy,
                100.0 * w.original.parameters_accuracy,
                w.unknown_words,
                w.words,
                w.unknown_words_original
            );
        }
        if let Some(c) = &self.choices {
            println!(
                "over every instance choice: some choice matches {:.2}%; a uniform choice \
                 {:.2}%; the most frequent plan {:.2}%; its expected share (the best guess under \
                 a uniform choice) {:.2}%, {:.2}% where some choice matches",
                100.0 * c.any_matches,
                100.0 * c.uniform_choice,
                100.0 * c.most_frequent_matches,
                100.0 * c.best_guess_expected,
                100.0 * c.best_guess_expected_expressible
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_choice_ceiling_counts_plans_by_how_many_choices_make_them() {
        let (a, b) = (
            "Navigation countertop, PickupObject mug".to_string(),
            "Navigation cabinet, OpenObject cabinet, PickupObject mug, CloseObject cabinet",
        );
        let plans = vec![a.clone(), a.clone(), b.to_string()];
        // The truth is the plan of one choice in three; the most frequent plan is the other.
        let rare = ChoiceCeiling::of_episode(&plans, b);
        assert_eq!(rare.any_matches, 1.0);
        assert!((rare.uniform_choice - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(rare.most_frequent_matches, 0.0);
        assert!((rare.best_guess_expected - 2.0 / 3.0).abs() < 1e-12);
        // A truth no choice makes still has a best guess, but is not expressible.
        let never = ChoiceCeiling::of_episode(&plans, "Navigation fridge, PickupObject mug");
        assert_eq!((never.any_matches, never.uniform_choice), (0.0, 0.0));
        assert!((never.best_guess_expected - 2.0 / 3.0).abs() < 1e-12);
        let mean = ChoiceCeiling::mean(&[rare, never, ChoiceCeiling::of_episode(&plans, &a)]);
        assert!((mean.any_matches - 2.0 / 3.0).abs() < 1e-12);
        assert!((mean.uniform_choice - 1.0 / 3.0).abs() < 1e-12);
        assert!((mean.most_frequent_matches - 1.0 / 3.0).abs() < 1e-12);
        assert!((mean.best_guess_expected - 2.0 / 3.0).abs() < 1e-12);
        // Over the two expressible episodes only.
        assert!((mean.best_guess_expected_expressible - 2.0 / 3.0).abs() < 1e-12);
    }
}
