//! Adds the joint reading's label pairs (`GoalParser::learn_pairs`) to a goal parser fitted
//! before it existed, from the same training data, leaving its heads as they are. A parser
//! fitted now learns them itself.
//!
//! `cargo run --release -p planner --example learn_parser_pairs -- TRAIN.jsonl.gz CHECKPOINT`

use std::path::PathBuf;

use planner::goal_parse::{GoalParse, GoalParser};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args_os().skip(1).map(PathBuf::from);
    let (Some(data), Some(dir)) = (args.next(), args.next()) else {
        return Err("usage: learn_parser_pairs TRAIN.jsonl.gz CHECKPOINT".into());
    };
    let mut parser = GoalParser::load(&dir)?;
    let mut targets = Vec::new();
    for record in envs::alfred::read_records(&data)? {
        let t = record.parse()?;
        let params = t.pddl_params.clone().unwrap_or_default();
        // One target per annotated goal, as the fit sees them.
        let target = GoalParse::from_params(t.task_type.as_deref().unwrap_or(""), &params);
        targets.extend(std::iter::repeat_n(target, t.turk_annotations.anns.len()));
    }
    parser.learn_pairs(&targets);
    parser.save(&dir)?;
    println!(
        "{}: label pairs of {} training goals added",
        dir.display(),
        targets.len()
    );
    Ok(())
}
