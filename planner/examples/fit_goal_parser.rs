//! Fits a checkpoint's goal parser (`planner::goal_parse`, attention pooling, with its label
//! pairs) on every distinct annotated goal of ALFRED train and writes it into the checkpoint,
//! leaving the decoder as it is. The goals' token states come from a training run's cache where
//! RUN is given, else from the bundled goal encoder.
//!
//! `cargo run --release -p planner --example fit_goal_parser -- TRAIN.jsonl.gz CHECKPOINT [RUN]`

mod common;

use planner::goal_parse::{GoalParser, Pooling};
use planner::text_encoder::GOAL_DIM;

fn main() -> Result<(), common::Error> {
    let common::TrainGoals {
        other: dir,
        targets,
        blocks,
    } = common::train_goals("usage: fit_goal_parser TRAIN.jsonl.gz CHECKPOINT [RUN]")?;
    let (parser, report) = GoalParser::fit(&blocks, GOAL_DIM, &targets, Pooling::Attention)?;
    println!(
        "{} goals; {:.2}% of {} held-out goals read whole ({})",
        targets.len(),
        100.0 * report.all_right,
        report.held_out,
        report
            .per_head
            .iter()
            .map(|(h, a)| format!("{h} {:.2}%", 100.0 * a))
            .collect::<Vec<_>>()
            .join(", ")
    );
    parser.save(&dir)?;
    println!("{}: goal parser written", dir.display());
    Ok(())
}
