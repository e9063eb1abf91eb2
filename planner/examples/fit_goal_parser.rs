//! Fits a checkpoint's goal parser (`planner::goal_parse`, attention pooling, with its label
//! pairs) on every distinct annotated goal of ALFRED train and writes it into the checkpoint,
//! leaving the decoder as it is. The goals' token states come from a training run's cache where
//! RUN is given, else from the bundled goal encoder.
//!
//! `cargo run --release -p planner --example fit_goal_parser -- TRAIN.jsonl.gz CHECKPOINT [RUN]`

mod common;

use std::path::PathBuf;

use planner::goal_parse::{GoalParser, Pooling};
use planner::text_encoder::GOAL_DIM;

fn main() -> Result<(), common::Error> {
    let mut args = std::env::args_os().skip(1).map(PathBuf::from);
    let (Some(train), Some(dir)) = (args.next(), args.next()) else {
        return Err("usage: fit_goal_parser TRAIN.jsonl.gz CHECKPOINT [RUN]".into());
    };
    let run = args.next();
    let (texts, targets) = common::distinct_goals(&train)?;
    let blocks = common::token_states(&texts, run.as_deref())?;
    let (parser, report) = GoalParser::fit(&blocks, GOAL_DIM, &targets, Pooling::Attention)?;
    println!(
        "{} goals; {:.2}% of {} held-out goals read whole ({})",
        texts.len(),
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
