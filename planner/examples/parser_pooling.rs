//! Compares the goal parser's poolings (`Pooling::MeanMax`, `Pooling::Attention`) fitted on the
//! same train goals: the fit's held-out tenth of them, and every goal of a validation split
//! read whole by the joint reading, the figure `scene-llm plan` reports.
//!
//! `cargo run --release -p planner --example parser_pooling -- TRAIN.jsonl.gz VALID.jsonl.gz [RUN]`
//! where RUN holds a training run's cached goal states (`goals.json`, `goals.safetensors`).

mod common;

use planner::goal_parse::{annotated_goals, GoalParser, Pooling};
use planner::text_encoder::GOAL_DIM;

fn main() -> Result<(), common::Error> {
    let common::TrainGoals {
        other: valid,
        targets,
        blocks,
    } = common::train_goals("usage: parser_pooling TRAIN.jsonl.gz VALID.jsonl.gz [RUN]")?;
    let (valid_texts, valid_targets): (Vec<String>, Vec<_>) =
        annotated_goals(&valid)?.into_iter().unzip();
    let valid_states = common::token_states(&valid_texts, None)?;
    for pooling in [Pooling::MeanMax, Pooling::Attention] {
        let start = std::time::Instant::now();
        let (parser, report) = GoalParser::fit(&blocks, GOAL_DIM, &targets, pooling)?;
        let secs = start.elapsed().as_secs_f64();
        let (mut whole, mut object, mut dest) = (0, 0, 0);
        for (t, s) in valid_targets.iter().zip(&valid_states) {
            let p = parser.parse(s)?;
            whole += usize::from(&p == t);
            object += usize::from(p.object == t.object);
            dest += usize::from(p.destination == t.destination);
        }
        let pct = |n: usize| 100.0 * n as f64 / valid_targets.len().max(1) as f64;
        println!(
            "{pooling:?}: fit {secs:.0} s; held-out {:.2}% whole ({}); valid {:.2}% whole \
             (object {:.2}, destination {:.2})",
            100.0 * report.all_right,
            report
                .per_head
                .iter()
                .map(|(h, a)| format!("{h} {:.2}", 100.0 * a))
                .collect::<Vec<_>>()
                .join(", "),
            pct(whole),
            pct(object),
            pct(dest),
        );
    }
    Ok(())
}
