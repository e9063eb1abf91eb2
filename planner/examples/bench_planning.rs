//! The bundled Scene-LLM's two questions of a high-level step, timed on real inputs: the "I
//! saw" of a look-around frame (`SceneLlm::describe`) and the planning query
//! (`SceneLlm::next_step`, goal parser and goal constraint on, as the loop asks it) after 0, 2
//! and 4 ground-truth steps, on the start of 14 valid_seen trajectories spread over the file.
//! Both on candle's graph (`SCENE_LLM_DECODE=graph`, the path before the row decoder) and on the
//! row decoder (the default for `tiny`), in one run: the median of each, their ratio, and
//! whether the two answered every question alike. Threads are pinned as `scene-llm` pins them;
//! `RAYON_NUM_THREADS=1` times them as one of `eval --workers 2`'s workers runs them.
//!
//! With a CHECKPOINT, its default decoding one token a pass against its "I saw" draft
//! (`planner::saw_draft`) instead.
//!
//! `cargo run --release -p planner --example bench_planning [-- ROUNDS [CHECKPOINT]]`

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use envs::alfred::{ground_truth_plan, read_records, Constants, Layouts};
use envs::Simulator;
use planner::data::inputs::inputs_of;
use planner::data::inputs::EpisodeInput;
use planner::scene_llm::{Decoding, Query, SceneLlm};

type Res<T> = Result<T, Box<dyn std::error::Error>>;

const TRAJECTORIES: usize = 14;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn main() -> Res<()> {
    let mut args = std::env::args().skip(1);
    let rounds: usize = args
        .next()
        .map_or(Ok(3), |r| r.parse())
        .map_err(|e| format!("ROUNDS: {e}"))?;
    let checkpoint = args.next().map(std::path::PathBuf::from);
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data");
    let alfred = root.join("alfred");
    let constants = Constants::load(&alfred.join("constants.json"))?;
    let layouts = Layouts::load(&alfred.join("layouts.json.gz"))?;
    planner::model::pin_thread_count();
    // The bundled model on the graph against the rows; a checkpoint one token a pass against
    // its "I saw" draft, both with its default decoding.
    let (first, second, names) = match &checkpoint {
        None => {
            let load = |d| SceneLlm::load_decoding(&root.join("model"), &constants, d);
            (
                load(Decoding::Graph(None))?,
                load(Decoding::Rows(None))?,
                ["candle graph", "row decoder"],
            )
        }
        Some(dir) => {
            let mut plain = SceneLlm::load(dir, &constants)?;
            plain.set_draft(None);
            let drafted = SceneLlm::load(dir, &constants)?;
            (plain, drafted, ["no draft", "draft"])
        }
    };
    let (graph, rows) = (first, second);
    let card = rows.card();
    let records = read_records(&alfred.join("valid_seen.jsonl.gz"))?;
    let every = (records.len() / TRAJECTORIES).max(1);
    let chosen: Vec<_> = records
        .into_iter()
        .step_by(every)
        .take(TRAJECTORIES)
        .collect();
    let sim = Simulator::new(Arc::new(layouts), Arc::new(constants.clone()));
    let inputs = inputs_of(&chosen, &sim, &constants, card.tokens, card.saw)?;
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_default();
    println!(
        "{} frames and {} queries, {rounds} rounds, RAYON_NUM_THREADS={threads}",
        inputs.iter().map(|i| i.frames.len()).sum::<usize>(),
        inputs.len() * 3
    );
    let models = [(names[0], &graph), (names[1], &rows)];
    let times = time(&models, &inputs, &constants, rounds)?;
    if let Some(first) = times.first().and_then(|t| t.answers.first()) {
        println!("first \"I saw\": {first}");
    }
    for ((name, _), t) in models.iter().zip(&times) {
        println!(
            "{name:>12}: \"I saw\" (describe) median {:.2} ms, {:.1} passes; planning query \
             (next_step) median {:.2} ms",
            median(t.saw.clone()) * 1e3,
            t.passes as f64 / t.saw.len().max(1) as f64,
            median(t.plan.clone()) * 1e3
        );
    }
    if let [g, r] = times.as_slice() {
        // Each question was asked of both models back to back: the ratio of each pair's times
        // cancels the machine's drift (the median of the ratios).
        let ratio = |a: &[f64], b: &[f64]| median(a.iter().zip(b).map(|(x, y)| x / y).collect());
        println!(
            "{} against {} (median of per-question ratios): \"I saw\" {:.2}x, planning query \
             {:.2}x faster; answers {}",
            names[1],
            names[0],
            ratio(&g.saw, &r.saw),
            ratio(&g.plan, &r.plan),
            if g.answers == r.answers {
                "identical"
            } else {
                "DIFFER"
            }
        );
    }
    Ok(())
}

#[derive(Default)]
struct Timing {
    saw: Vec<f64>,
    /// Passes after the prompts of every timed "I saw".
    passes: usize,
    plan: Vec<f64>,
    answers: Vec<String>,
}

/// Every round asks every question of each model in turn; the first, untimed, warms the caches
/// a long evaluation keeps warm (the goals' tokens, the step masks, the lookahead's guesses).
fn time(
    models: &[(&str, &SceneLlm)],
    inputs: &[EpisodeInput],
    constants: &Constants,
    rounds: usize,
) -> Res<Vec<Timing>> {
    let mut out: Vec<Timing> = models.iter().map(|_| Timing::default()).collect();
    for round in 0..=rounds {
        for t in &mut out {
            t.answers.clear();
        }
        for input in inputs {
            for (features, _) in &input.frames {
                for ((_, model), t) in models.iter().zip(&mut out) {
                    let start = Instant::now();
                    let (text, passes) = model.describe_counted(features)?;
                    if round > 0 {
                        t.saw.push(start.elapsed().as_secs_f64());
                        t.passes += passes;
                    }
                    t.answers.push(text);
                }
            }
            let goal = input
                .trajectory
                .turk_annotations
                .anns
                .first()
                .map_or("", |a| a.task_desc.as_str());
            let truth: Vec<String> = ground_truth_plan(&input.trajectory, constants)?
                .steps()
                .map(ToString::to_string)
                .collect();
            for done in [0, 2, 4] {
                let done = &truth[..done.min(truth.len())];
                let query = Query {
                    supports: Some(&input.supports),
                    ..Query::new(&input.scene, &input.description, goal)
                        .seeing(&input.seen)
                        .after(done)
                };
                for ((_, model), t) in models.iter().zip(&mut out) {
                    let start = Instant::now();
                    let step = model.next_step(&query)?;
                    if round > 0 {
                        t.plan.push(start.elapsed().as_secs_f64());
                    }
                    t.answers.push(step);
                }
            }
        }
    }
    Ok(out)
}
