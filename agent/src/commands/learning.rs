//! `scene-llm train` and `scene-llm plan`: static-planning pairs from the expert data, the
//! `tiny` backbone trained on them, and static HLP measured with grammar-constrained decoding.

use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{bail, Context, Result};
use candle_core::{Device, Tensor};
use envs::alfred::{ground_truth_plan, plans_match, read_records, Constants, Trajectory};
use envs::Simulator;
use indicatif::{ProgressBar, ProgressStyle};
use planner::backbone::BackboneSpec;
use planner::data::{frame_pair, plan_sequence, PlanningPair};
use planner::goal_parse::{GoalParse, GoalParser};
use planner::model::{LlamaConfig, LoraConfig};
use planner::prompt::StepWords;
use planner::saw::{describe, SawFormat, SawReader, SawScores};
use planner::train::{Example, Stage, TrainConfig, Trainer};
use planner::vocab;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use agent::data::StaticData;
use agent::pictures;
use agent::planning::{step_words, tokenizer_3d, ModelPlanner};
use planner::tokens::{TokenRecipe, Tokenizer3d};

fn bar(len: usize, what: &str) -> Result<ProgressBar> {
    let bar = ProgressBar::new(len as u64);
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{elapsed_precise}} [{{bar:40}}] {{pos}}/{{len}} {what} {{msg}}"
        ))?
        .progress_chars("=> "),
    );
    Ok(bar)
}

/// What static planning starts from, per trajectory.
struct EpisodeInput {
    trajectory: Trajectory,
    /// The initial frame's "I saw" text.
    description: String,
    /// The true initial state (for the symbolic planner only).
    state: envs::WorldState,
    /// Scene tokens of the look-around at the start.
    scene: Vec<f32>,
    /// Frame tokens (camera coordinates) and descriptions of two look-around frames.
    frames: Vec<(Vec<f32>, String)>,
    /// The object classes the look-around showed.
    seen: std::collections::BTreeSet<String>,
    /// What the look-around showed each object resting on.
    supports: planner::supports::Supports,
}

fn episode_inputs(
    records_path: &Path,
    statics: &StaticData,
    limit: Option<usize>,
    recipe: TokenRecipe,
    saw: SawFormat,
) -> Result<Vec<EpisodeInput>> {
    let records = read_records(records_path)
        .with_context(|| format!("reading {}", records_path.display()))?;
    inputs_of(records, statics, limit, recipe, saw)
}

fn inputs_of(
    mut records: Vec<envs::alfred::Record>,
    statics: &StaticData,
    limit: Option<usize>,
    recipe: TokenRecipe,
    saw: SawFormat,
) -> Result<Vec<EpisodeInput>> {
    if let Some(n) = limit {
        records.truncate(n);
    }
    let sim = Simulator::new(statics.layouts.clone(), statics.constants.clone());
    let tokens = tokenizer_3d(recipe)?;
    let places = agent::planning::places(&statics.constants);
    let progress = bar(records.len(), "trajectories looked around")?;
    let out: Vec<Result<EpisodeInput>> = records
        .par_iter()
        .enumerate()
        .map_init(
            || (sim.clone(), tokens.clone()),
            |(sim, tokens), (i, r)| {
                let t = r.parse()?;
                sim.reset_trajectory(&t)?;
                let state = envs::Env::world_state(sim)?;
                let frames = planner::loop_data::look_around(sim)?;
                let mut memory = tokens.memory()?;
                let mut seen = std::collections::BTreeSet::new();
                let mut supports = planner::supports::Supports::default();
                for f in &frames {
                    memory.update(&tokens.frame_voxels(f)?)?;
                    seen.extend(f.visible_classes());
                    supports.frame(f, &places);
                }
                // A look-around changes nothing: every frame shows the start state.
                let description = describe(&frames[0], &state, saw);
                // The start frame and one other, varied by trajectory.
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
                progress.inc(1);
                Ok(EpisodeInput {
                    scene: tokens.scene_features(&memory),
                    trajectory: t,
                    description,
                    state,
                    frames: frame_pairs,
                    seen,
                    supports,
                })
            },
        )
        .collect();
    progress.finish_and_clear();
    out.into_iter().collect()
}

/// Plan sequences and frame pairs, and the feature blocks they point at (scene tokens of trajectory
/// i at 3i, its two frames at 3i + 1 and 3i + 2).
fn pairs_of(
    inputs: &[EpisodeInput],
    constants: &Constants,
    words: &StepWords,
) -> Result<(Vec<PlanningPair>, Vec<Vec<f32>>)> {
    let mut pairs = Vec::new();
    let mut features = Vec::with_capacity(inputs.len() * 3);
    for (i, input) in inputs.iter().enumerate() {
        let t = &input.trajectory;
        let plan = ground_truth_plan(t, constants)?;
        features.push(input.scene.clone());
        for (k, ann) in t.turk_annotations.anns.iter().enumerate() {
            let task_type = t.task_type.clone().unwrap_or_default();
            let mut sequence = plan_sequence(
                &t.task,
                k,
                &task_type,
                &ann.task_desc,
                &input.description,
                &plan,
                words,
            );
            sequence.features = Some(3 * i);
            pairs.push(sequence);
        }
        for (j, (f, description)) in input.frames.iter().enumerate() {
            features.push(f.clone());
            pairs.push(frame_pair(&t.task, 3 * i + 1 + j, description));
        }
    }
    Ok((pairs, features))
}

fn save_features(path: &Path, features: &[Vec<f32>], dim: usize) -> Result<()> {
    let map = features
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let rows = f.len() / dim;
            Ok((
                format!("f{i}"),
                Tensor::from_slice(f, (rows, dim), &Device::Cpu)?,
            ))
        })
        .collect::<Result<std::collections::HashMap<_, _>>>()?;
    agent::files::replace_with(path, |tmp| Ok(candle_core::safetensors::save(&map, tmp)?))
}

fn load_features(path: &Path, dim: usize) -> Result<Vec<Vec<f32>>> {
    let map = candle_core::safetensors::load(path, &Device::Cpu)
        .with_context(|| format!("reading {}", path.display()))?;
    let mut out = vec![Vec::new(); map.len()];
    for (name, t) in map {
        let i: usize = name
            .strip_prefix('f')
            .and_then(|n| n.parse().ok())
            .filter(|&i| i < out.len())
            .with_context(|| format!("{}: unexpected tensor {name}", path.display()))?;
        let (_, d) = t.dims2()?;
        anyhow::ensure!(
            d == dim,
            "{}: {name} has {d} columns, expected {dim}",
            path.display()
        );
        out[i] = t.flatten_all()?.to_vec1()?;
    }
    Ok(out)
}

/// One JSON line per pair (what [`read_pairs`] reads back).
fn write_pairs(path: &Path, pairs: &[PlanningPair]) -> Result<()> {
    agent::files::replace_with(path, |tmp| {
        let mut w = std::io::BufWriter::new(std::fs::File::create(tmp)?);
        for p in pairs {
            writeln!(w, "{}", serde_json::to_string(p)?)?;
        }
        Ok(w.flush()?)
    })
}

fn read_pairs(path: &Path) -> Result<Vec<PlanningPair>> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    std::io::BufReader::new(file)
        .lines()
        .enumerate()
        .map(|(i, l)| {
            let l = l?;
            serde_json::from_str(&l).with_context(|| format!("{}: line {}", path.display(), i + 1))
        })
        .collect()
}

pub struct TrainArgs {
    pub data: PathBuf,
    pub out: PathBuf,
    pub stage: u8,
    pub steps: usize,
    pub batch: usize,
    /// `--lr`: a new run's peak (default [`DEFAULT_LR`]); a resumed run keeps its own unless
    /// this is given.
    pub learning_rate: Option<f64>,
    pub seed: u64,
    pub limit: Option<usize>,
    pub checkpoint_every: usize,
    /// Start from these weights (stage 2 after stage 1).
    pub init: Option<PathBuf>,
    /// Stop at this step, short of the schedule's `steps` (a resumable pause).
    pub until: Option<usize>,
    /// How the 3D tokens are made.
    pub tokens: TokenRecipe,
    /// Read the goal as goal tokens of the frozen encoder (`data/encoder`) instead of words.
    pub goal_tokens: bool,
    /// The "I saw" texts to train on.
    pub saw: SawFormat,
    /// The loop's own queries per train trajectory to add (0: none).
    pub loop_steps: usize,
    /// More frame–language pairs per train trajectory to add (0: none).
    pub frame_steps: usize,
    /// Percent of a stage-2 batch given to frame–language pairs.
    pub frame_share: u64,
    /// Write the goal parser's sentence into the planning prompts (needs `goal_tokens`).
    pub goal_parse: bool,
    /// Which language model, and how stage 2 trains it.
    pub backbone: BackboneArgs,
}

/// `train`'s backbone options.
#[derive(Clone, Debug, clap::Args)]
pub struct BackboneArgs {
    /// The language model Scene-LLM extends: tiny (trained from scratch on the data's words),
    /// gguf:PATH or hf:DIR (a pretrained Llama with its own tokenizer; the checkpoint names it
    /// by path and SHA-256). A resumed run and --init read it from their checkpoint.
    #[arg(long)]
    pub backbone: Option<BackboneSpec>,
    /// Stage 2: rank of the LoRA adapter on the LLM's projections (a pretrained backbone's
    /// default is 8; tiny trains whole unless this is given).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=4096))]
    pub lora_rank: Option<u64>,
    /// Stage 2: LoRA's α (the update is scaled by α / rank).
    #[arg(long, default_value_t = 16.0)]
    pub lora_alpha: f64,
    /// Stage 2: the projections LoRA adapts (q_proj, k_proj, v_proj, o_proj, gate_proj,
    /// up_proj, down_proj), comma-separated.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "q_proj,k_proj,v_proj,o_proj"
    )]
    pub lora_targets: Vec<String>,
    /// Stage 2: scale LoRA by α / √rank (rsLoRA).
    #[arg(long)]
    pub rslora: bool,
    /// Stage 2 on a pretrained backbone: train all its weights instead of LoRA (small models:
    /// the checkpoint then holds them).
    #[arg(long, conflicts_with = "lora_rank")]
    pub full_finetune: bool,
}

/// LoRA rank of stage 2 on a pretrained backbone unless `--lora-rank` says otherwise.
const DEFAULT_LORA_RANK: usize = 8;

impl BackboneArgs {
    fn lora(&self, rank: usize) -> LoraConfig {
        LoraConfig {
            rank,
            alpha: self.lora_alpha,
            targets: self.lora_targets.clone(),
            rslora: self.rslora,
        }
    }

    /// Make stage 2 train what it is asked to: the adapter (asked for, already on, or a
    /// pretrained base's default), or the whole LLM. Stage 1 trains the projection only.
    fn prepare(&self, trainer: &mut Trainer, stage: Stage, seed: u64) -> Result<()> {
        if stage == Stage::One {
            anyhow::ensure!(
                self.lora_rank.is_none() && !self.full_finetune,
                "--lora-rank and --full-finetune choose what stage 2 trains; stage 1 trains the \
                 projection only"
            );
            return Ok(());
        }
        if self.full_finetune {
            return Ok(trainer.fine_tune_whole()?);
        }
        let rank = match (self.lora_rank, &trainer.state().lora) {
            (Some(rank), _) => usize::try_from(rank)?,
            (None, Some(_)) => return Ok(()),
            (None, None) if !trainer.state().saves_llm() => DEFAULT_LORA_RANK,
            (None, None) => return Ok(()),
        };
        Ok(trainer.attach_lora(self.lora(rank), seed)?)
    }
}

/// Move each planning sequence's goal out of its prompt words into a goal-token block:
/// `pairs[i].goal` indexes the returned blocks (one per distinct goal text). The blocks are
/// cached in `out` (`goals.json` lists the texts, `goals.safetensors` holds their states).
/// Each block comes with the parameters of the first trajectory that has its text.
fn goal_blocks(
    pairs: &mut [PlanningPair],
    data: &Path,
    out: &Path,
) -> Result<(Vec<Vec<f32>>, Vec<GoalParse>)> {
    let mut goal_of: std::collections::HashMap<(String, usize), (String, GoalParse)> =
        std::collections::HashMap::new();
    for record in read_records(data).with_context(|| format!("reading {}", data.display()))? {
        let t = record.parse()?;
        let params = t.pddl_params.clone().unwrap_or_default();
        let target = GoalParse::from_params(t.task_type.as_deref().unwrap_or(""), &params);
        for (k, a) in t.turk_annotations.anns.iter().enumerate() {
            goal_of.insert((t.task.clone(), k), (a.task_desc.clone(), target.clone()));
        }
    }
    let mut targets: Vec<GoalParse> = Vec::new();
    let mut texts: Vec<String> = Vec::new();
    let mut index: BTreeMap<String, usize> = BTreeMap::new();
    for p in pairs.iter_mut() {
        if p.task_type == planner::data::FRAME_PAIR {
            continue;
        }
        let (goal, target) = goal_of
            .get(&(p.task.clone(), p.repeat_idx))
            .with_context(|| {
                format!(
                    "{}: no annotation {} of {} for a cached planning pair (was OUT made from \
                     other data?)",
                    data.display(),
                    p.repeat_idx,
                    p.task
                )
            })?;
        let stripped = planner::prompt::without_task(&p.prompt, goal);
        anyhow::ensure!(
            stripped != p.prompt,
            "the planning prompt of {}#{} does not hold its goal {goal:?}",
            p.task,
            p.repeat_idx
        );
        p.prompt = stripped;
        let next = texts.len();
        let i = *index.entry(goal.clone()).or_insert(next);
        if i == next {
            texts.push(goal.clone());
            targets.push(target.clone());
        }
        p.goal = Some(i);
    }
    let (texts_path, states_path) = (out.join("goals.json"), out.join("goals.safetensors"));
    let dim = planner::text_encoder::GOAL_DIM;
    if texts_path.exists() && states_path.exists() {
        let cached: Vec<String> = serde_json::from_str(&std::fs::read_to_string(&texts_path)?)
            .with_context(|| format!("reading {}", texts_path.display()))?;
        if cached == texts {
            return Ok((load_features(&states_path, dim)?, targets));
        }
    }
    let encoder = planner::text_encoder::TextEncoder::load(&envs::bundled::ENCODER.require()?)
        .context("loading the goal encoder")?;
    anyhow::ensure!(
        encoder.dim() == dim,
        "the goal encoder is {} wide, not {dim}",
        encoder.dim()
    );
    let progress = bar(texts.len(), "goals encoded")?;
    let blocks = texts
        .par_iter()
        .map(|t| {
            progress.inc(1);
            Ok(encoder.token_states(t)?)
        })
        .collect::<Result<Vec<_>>>()?;
    progress.finish_and_clear();
    save_features(&states_path, &blocks, dim)?;
    agent::files::write_atomic(&texts_path, serde_json::to_string(&texts)?.as_bytes())?;
    Ok((blocks, targets))
}

/// Writes the goal parser's sentence into every planning prompt that reads a goal block: the
/// parser of `out` when a resumed run has one, else one fitted on the blocks and saved there.
fn add_goal_lines(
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
        // The decoder being continued was trained on this parser's sentences.
        let parser = GoalParser::load(init)?;
        parser.save(out)?;
        parser
    } else {
        let (parser, report) = GoalParser::fit(
            blocks,
            planner::text_encoder::GOAL_DIM,
            targets,
            planner::goal_parse::Pooling::Attention,
        )
        .context("fitting the goal parser")?;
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
        parser.save(out)?;
        parser
    };
    let sentences = blocks
        .iter()
        .map(|b| Ok(parser.parse(b)?.sentence()))
        .collect::<Result<Vec<String>>>()?;
    for p in pairs.iter_mut() {
        if let Some(g) = p.goal {
            let s = sentences.get(g).with_context(|| {
                format!("goal block {g} of {}#{} is missing", p.task, p.repeat_idx)
            })?;
            p.prompt = planner::prompt::with_goal_line(&p.prompt, s);
        }
    }
    Ok(())
}

/// What the cached pairs and features of a run were made from: the data (its canonical path
/// and a digest of its bytes, or of a folder's file names, sizes and times), `--limit`, the 3D
/// token recipe and the "I saw" format. A cache made from anything else is rebuilt.
fn cache_key(args: &TrainArgs) -> Result<serde_json::Value> {
    let data = std::fs::canonicalize(&args.data)
        .with_context(|| format!("reading {}", args.data.display()))?;
    let digest =
        envs::files::digest(&data).with_context(|| format!("reading {}", data.display()))?;
    Ok(serde_json::json!({
        "data": data.display().to_string(),
        "data_digest": digest,
        "limit": args.limit,
        "tokens": format!("{:?}", args.tokens),
        "saw": args.saw.name(),
    }))
}

/// Whether the cache beside `key_path` was made from `key`. A cache from before caches were
/// keyed (no key file) is trusted, with a warning, so long runs keep their caches.
fn cache_is_for(key_path: &Path, key: &serde_json::Value, pairs: &Path) -> Result<bool> {
    if !key_path.exists() {
        eprintln!(
            "warning: {} has no key ({}); reusing it as it is — delete it to rebuild",
            pairs.display(),
            key_path.display()
        );
        return Ok(true);
    }
    let text = std::fs::read_to_string(key_path)
        .with_context(|| format!("reading {}", key_path.display()))?;
    let old: serde_json::Value = serde_json::from_str(&text).unwrap_or(serde_json::Value::Null);
    if &old != key {
        eprintln!(
            "{} was made from other inputs ({}); building it again",
            pairs.display(),
            key_path.display()
        );
    }
    Ok(&old == key)
}

pub fn train(statics: &StaticData, args: &TrainArgs) -> Result<()> {
    agent::files::check_output_dir(&args.out, "--out")?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    // Pairs depend on the "I saw" format; the plain ones keep their old name.
    let pairs_path = args.out.join(match args.saw {
        SawFormat::Plain => "pairs.jsonl".to_string(),
        other => format!("pairs-{}.jsonl", other.name()),
    });
    let stage = match args.stage {
        1 => Stage::One,
        2 => Stage::Two,
        s => anyhow::bail!("--stage must be 1 or 2, got {s}"),
    };
    // A resumed run of the same stage keeps its schedule; a new stage starts its own.
    let stored = if Trainer::has_checkpoint(&args.out) {
        Some(Trainer::read_state(&args.out)?.train).filter(|t| t.stage == stage)
    } else {
        None
    };
    // A resumed run keeps its peak unless --lr changes it (a lower schedule that keeps the
    // optimiser's moments: scripts/train_bundled.sh's third phase), which is said aloud.
    let learning_rate = if let Some(stored) = stored.map(|t| t.learning_rate) {
        match args.learning_rate {
            Some(lr) if lr != stored => {
                eprintln!(
                    "{}: resuming with the peak learning rate {lr} (--lr) instead of the {stored} \
                     it ran with",
                    args.out.display()
                );
                lr
            }
            _ => stored,
        }
    } else {
        args.learning_rate.unwrap_or(DEFAULT_LR)
    };
    let config = TrainConfig {
        stage,
        learning_rate,
        warmup_steps: (args.steps / 20).max(1),
        total_steps: args.steps,
        clip_norm: 1.0,
        weight_decay: 0.01,
    };
    let features_path = args.out.join("features.safetensors");
    let dim = tokenizer_3d(args.tokens)?.feature_dim();
    let key_path = pairs_path.with_extension("key.json");
    let key = cache_key(args)?;
    let (mut pairs, mut features) = if pairs_path.exists()
        && features_path.exists()
        && cache_is_for(&key_path, &key, &pairs_path)?
    {
        (
            read_pairs(&pairs_path)?,
            load_features(&features_path, dim)?,
        )
    } else {
        let inputs = episode_inputs(&args.data, statics, args.limit, args.tokens, args.saw)?;
        let (pairs, features) =
            pairs_of(&inputs, &statics.constants, &step_words(&statics.constants))?;
        save_features(&features_path, &features, dim)?;
        write_pairs(&pairs_path, &pairs)?;
        agent::files::write_atomic(&key_path, serde_json::to_string_pretty(&key)?.as_bytes())?;
        (pairs, features)
    };
    let loops = (args.loop_steps > 0).then(|| loop_pairs(statics, args));
    let frames = (args.frame_steps > 0).then(|| more_frame_pairs(statics, args));
    for more in [loops, frames].into_iter().flatten() {
        let (mut extra, blocks) = more?;
        for p in &mut extra {
            p.features = p.features.map(|i| i + features.len());
        }
        features.extend(blocks);
        pairs.extend(extra);
    }
    if let Some(bad) = pairs
        .iter()
        .filter_map(|p| p.features)
        .find(|&i| i >= features.len())
    {
        anyhow::bail!(
            "{} points at feature block {bad}, but {} holds {}",
            pairs_path.display(),
            features_path.display(),
            features.len()
        );
    }
    anyhow::ensure!(
        !args.goal_parse || args.goal_tokens,
        "--goal-parse reads the goal tokens' states: pass --goal-tokens too"
    );
    let resumed = Trainer::has_checkpoint(&args.out);
    let state_file = planner::train::Trainer::checkpoint_files(&args.out)?.join("state.json");
    let goals = if args.goal_tokens {
        let (blocks, targets) = goal_blocks(&mut pairs, &args.data, &args.out)?;
        if args.goal_parse {
            add_goal_lines(
                &mut pairs,
                &blocks,
                &targets,
                &args.out,
                resumed,
                args.init.as_deref(),
            )?;
        }
        blocks
    } else {
        Vec::new()
    };
    let mean_tokens =
        features.iter().map(|f| f.len() / dim).sum::<usize>() as f64 / features.len().max(1) as f64;
    eprintln!(
        "{} pairs, {} feature blocks of {mean_tokens:.1} tokens on average",
        pairs.len(),
        features.len()
    );
    let (frame_pairs, plan_pairs): (Vec<&PlanningPair>, Vec<&PlanningPair>) = pairs
        .iter()
        .partition(|p| p.task_type == planner::data::FRAME_PAIR);
    let (loop_pairs, plan_pairs): (Vec<&PlanningPair>, Vec<&PlanningPair>) = plan_pairs
        .into_iter()
        .partition(|p| p.task_type == LOOP_PAIR);
    anyhow::ensure!(
        !plan_pairs.is_empty() && !frame_pairs.is_empty(),
        "no planning or frame pairs from {}",
        args.data.display()
    );
    let mut trainer = if resumed {
        let t = Trainer::resume(&args.out, Some(config.clone()))?;
        eprintln!("resuming {} at step {}", args.out.display(), t.step_count());
        t
    } else if let Some(init) = &args.init {
        Trainer::load_weights(init)
            .with_context(|| format!("loading {}", init.display()))?
            .restart(config.clone())
    } else if let Some(spec) = args
        .backbone
        .backbone
        .as_ref()
        .filter(|s| **s != BackboneSpec::Tiny)
    {
        let backbone = spec.resolve()?;
        eprintln!("loading {}", backbone.name());
        Trainer::pretrained(backbone, dim, config.clone(), args.seed)?
    } else {
        let words = step_words(&statics.constants);
        let steps: Vec<String> = agent::planning::grammar_steps(&statics.constants)
            .iter()
            .map(|s| words.speak(s))
            .collect();
        let corpus = pairs
            .iter()
            .flat_map(|p| {
                [p.prompt.as_str(), p.answer.as_str()]
                    .into_iter()
                    .chain(p.follow.iter().flat_map(|(q, a)| [q.as_str(), a.as_str()]))
            })
            .chain(steps.iter().map(String::as_str));
        let tokenizer = vocab::word_level_tokenizer(corpus, 1)?;
        let model = LlamaConfig::tiny(tokenizer.get_vocab_size(true));
        Trainer::new(model, dim, tokenizer, config, args.seed)?
    };
    if let Some(spec) = &args.backbone.backbone {
        anyhow::ensure!(
            trainer.state().backbone.is(spec),
            "{} is built on {}, not {spec:?} (--backbone); a new backbone needs a new --out",
            if resumed {
                state_file.clone()
            } else {
                args.init.clone().unwrap_or_default()
            }
            .display(),
            trainer.state().backbone.name()
        );
    }
    args.backbone.prepare(&mut trainer, stage, args.seed)?;
    // The cached features of OUT were made with the recipe its checkpoint records.
    if resumed {
        anyhow::ensure!(
            trainer.state().tokens == args.tokens,
            "{} was trained on {} 3D tokens, not the {} asked for (--tokens)",
            state_file.display(),
            trainer.state().tokens.name(),
            args.tokens.name()
        );
    }
    trainer.set_token_recipe(args.tokens);
    if resumed {
        anyhow::ensure!(
            trainer.state().saw == args.saw,
            "{} was trained on {} \"I saw\" texts, not the {} asked for (--saw)",
            state_file.display(),
            trainer.state().saw.name(),
            args.saw.name()
        );
    }
    trainer.set_saw_format(args.saw);
    // A new run may start reading goal tokens (a fresh projection); a resumed one keeps what
    // it was trained on.
    if args.goal_tokens && !resumed {
        trainer.enable_goal_tokens(planner::text_encoder::GOAL_DIM, args.seed)?;
    }
    anyhow::ensure!(
        (trainer.state().goal_dim > 0) == args.goal_tokens,
        "{} reads the goal as {}; pass --goal-tokens {}",
        args.out.display(),
        if trainer.state().goal_dim > 0 {
            "goal tokens"
        } else {
            "words"
        },
        if args.goal_tokens {
            "only to a run that started with it"
        } else {
            "to go on"
        }
    );
    if resumed {
        anyhow::ensure!(
            trainer.state().goal_parse == args.goal_parse,
            "{} was trained {} the goal parser's sentence; {}",
            state_file.display(),
            if trainer.state().goal_parse {
                "with"
            } else {
                "without"
            },
            if trainer.state().goal_parse {
                "pass --goal-parse to go on"
            } else {
                "--goal-parse only starts with a new run"
            }
        );
    }
    trainer.set_goal_parse(args.goal_parse);
    let log_path = args.out.join("loss.csv");
    // One header, then the complete rows up to the checkpoint: rows written after it (before
    // a kill) are redone, and a row cut short is dropped.
    let mut text = String::from("step,loss,learning_rate\n");
    if log_path.exists() {
        let old = std::fs::read_to_string(&log_path)
            .with_context(|| format!("reading {}", log_path.display()))?;
        for row in old.lines() {
            let fields: Vec<&str> = row.split(',').collect();
            let step = fields.first().and_then(|s| s.parse::<usize>().ok());
            if fields.len() == 3
                && fields[2].parse::<f64>().is_ok()
                && step.is_some_and(|s| s <= trainer.step_count())
            {
                text.push_str(row);
                text.push('\n');
            }
        }
    }
    agent::files::write_atomic(&log_path, text.as_bytes())?;
    let mut log = std::fs::OpenOptions::new()
        .append(true)
        .open(&log_path)
        .with_context(|| format!("appending to {}", log_path.display()))?;
    let progress = bar(args.steps, "steps")?;
    progress.set_position(trainer.step_count() as u64);
    let last = args.until.unwrap_or(args.steps).min(args.steps);
    let start = trainer.step_count();
    agent::interrupt::install()?;
    let pools = Pools {
        plan: &plan_pairs,
        frame: &frame_pairs,
        looped: &loop_pairs,
        features: &features,
        goals: &goals,
        frame_share_percent: args.frame_share,
    };
    while trainer.step_count() < last {
        let step = trainer.step_count();
        // A deterministic pseudo-random batch per step (resumable: depends on the step only).
        let batch: Vec<Example> = (0..args.batch)
            .map(|i| pools.sample(step, i, args.seed, stage))
            .collect();
        let loss = trainer.step(&batch)?;
        writeln!(
            log,
            "{},{loss},{}",
            step + 1,
            trainer.state().train.learning_rate_at(step)
        )?;
        log.flush()?;
        progress.set_message(format!("loss {loss:.3}"));
        progress.inc(1);
        let stop = agent::interrupt::requested();
        if (step + 1) % args.checkpoint_every == 0 || step + 1 == last || stop {
            trainer.save(&args.out)?;
            plot_loss(&log_path, &args.out.join("loss.png"))?;
        }
        if stop {
            progress.finish_and_clear();
            bail!(agent::interrupt::Interrupted {
                kept: format!(
                    "{} is saved at step {} of {}",
                    args.out.display(),
                    trainer.step_count(),
                    args.steps
                ),
                resume: agent::interrupt::command_line(None),
            });
        }
    }
    progress.finish_and_clear();
    if trainer.step_count() == start {
        println!(
            "{} is already at step {start} (--steps {}{}): nothing to train; raise --steps to \
             go on",
            args.out.display(),
            args.steps,
            args.until
                .map_or_else(String::new, |u| format!(", --until {u}"))
        );
    } else {
        println!(
            "trained steps {} to {} into {}",
            start + 1,
            trainer.step_count(),
            args.out.display()
        );
    }
    Ok(())
}

/// `train --lr` of a new run.
pub const DEFAULT_LR: f64 = 1e-3;

/// Share of planning pairs whose 3D tokens are dropped, so one checkpoint also serves the
/// text-only ablation.
const TEXT_ONLY_PERCENT: u64 = 20;
/// Share of planning slots given to the loop's own queries (with `--loop-steps`).
const LOOP_SHARE_PERCENT: u64 = 30;
/// The task type of the loop's queries.
const LOOP_PAIR: &str = "loop";

/// Pairs made by replaying every train trajectory (`per_record` gives each one's pairs and
/// their feature blocks), cached in OUT as NAME.jsonl and NAME.safetensors under the run's
/// cache key. Feature indices count from 0 in the returned blocks.
fn replayed_pairs(
    statics: &StaticData,
    args: &TrainArgs,
    name: &str,
    what: &str,
    per_record: impl Fn(&mut Simulator, &mut Tokenizer3d, &Trajectory) -> Result<Vec<(PlanningPair, Vec<f32>)>>
        + Sync,
) -> Result<(Vec<PlanningPair>, Vec<Vec<f32>>)> {
    let (pairs_path, features_path) = (
        args.out.join(format!("{name}.jsonl")),
        args.out.join(format!("{name}.safetensors")),
    );
    let dim = tokenizer_3d(args.tokens)?.feature_dim();
    let key_path = pairs_path.with_extension("key.json");
    let key = cache_key(args)?;
    if pairs_path.exists() && features_path.exists() && cache_is_for(&key_path, &key, &pairs_path)?
    {
        return Ok((
            read_pairs(&pairs_path)?,
            load_features(&features_path, dim)?,
        ));
    }
    let mut records =
        read_records(&args.data).with_context(|| format!("reading {}", args.data.display()))?;
    if let Some(n) = args.limit {
        records.truncate(n);
    }
    let sim = Simulator::new(statics.layouts.clone(), statics.constants.clone());
    let tokens = tokenizer_3d(args.tokens)?;
    let progress = bar(records.len(), what)?;
    let per: Vec<Result<Vec<(PlanningPair, Vec<f32>)>>> = records
        .par_iter()
        .map_init(
            || (sim.clone(), tokens.clone()),
            |(sim, tokens), r| {
                let out = per_record(sim, tokens, &r.parse()?);
                progress.inc(1);
                out
            },
        )
        .collect();
    progress.finish_and_clear();
    let mut pairs = Vec::new();
    let mut blocks = Vec::new();
    for r in per {
        for (mut p, f) in r? {
            p.features = Some(blocks.len());
            blocks.push(f);
            pairs.push(p);
        }
    }
    save_features(&features_path, &blocks, dim)?;
    write_pairs(&pairs_path, &pairs)?;
    agent::files::write_atomic(&key_path, serde_json::to_string_pretty(&key)?.as_bytes())?;
    Ok((pairs, blocks))
}

/// The loop's queries along every expert trajectory (`planner::loop_data`), at most
/// `--loop-steps` per trajectory (spread over its plan), each under one of its annotations in
/// turn.
fn loop_pairs(
    statics: &StaticData,
    args: &TrainArgs,
) -> Result<(Vec<PlanningPair>, Vec<Vec<f32>>)> {
    let words = step_words(&statics.constants);
    replayed_pairs(
        statics,
        args,
        &format!("loop-{}-{}", args.saw.name(), args.loop_steps),
        "trajectories replayed for the loop's queries",
        |sim, tokens, t| {
            let plan = ground_truth_plan(t, &statics.constants)?;
            let spoken: Vec<String> = plan.steps().map(|s| words.speak(&s.to_string())).collect();
            let all = planner::loop_data::loop_steps(sim, tokens, t, &plan, args.saw)?;
            let keep = args.loop_steps.min(all.len());
            let anns = &t.turk_annotations.anns;
            Ok((0..keep)
                .filter_map(|j| {
                    let step = &all[j * all.len() / keep.max(1)];
                    let ann = anns.get(j % anns.len().max(1))?;
                    let answer = spoken.get(step.done).map_or("Stop", String::as_str);
                    Some((
                        PlanningPair {
                            task: t.task.clone(),
                            repeat_idx: j % anns.len(),
                            task_type: LOOP_PAIR.to_string(),
                            prompt: planner::prompt::planning_query(
                                &step.description,
                                &ann.task_desc,
                                &spoken[..step.done.min(spoken.len())],
                            )
                            .after,
                            answer: format!("{answer}{}", planner::prompt::STEP_END),
                            follow: Vec::new(),
                            features: None,
                            goal: None,
                        },
                        step.scene.clone(),
                    ))
                })
                .collect())
        },
    )
}

/// `--frame-steps` more frame–language pairs per train trajectory
/// (`planner::loop_data::interaction_frames`).
fn more_frame_pairs(
    statics: &StaticData,
    args: &TrainArgs,
) -> Result<(Vec<PlanningPair>, Vec<Vec<f32>>)> {
    replayed_pairs(
        statics,
        args,
        &format!("frames-{}-{}", args.saw.name(), args.frame_steps),
        "trajectories replayed for frames",
        |sim, tokens, t| {
            let frames =
                planner::loop_data::interaction_frames(sim, tokens, t, args.saw, args.frame_steps)?;
            Ok(frames
                .into_iter()
                .map(|f| (frame_pair(&t.task, 0, &f.description), f.features))
                .collect())
        },
    )
}

/// What a batch draws from.
struct Pools<'a> {
    plan: &'a [&'a PlanningPair],
    frame: &'a [&'a PlanningPair],
    looped: &'a [&'a PlanningPair],
    features: &'a [Vec<f32>],
    goals: &'a [Vec<f32>],
    /// Percent of a stage-2 batch's slots given to frame pairs.
    frame_share_percent: u64,
}

impl Pools<'_> {
    /// A deterministic pseudo-random example per (step, slot): a resumed run draws the same
    /// ones.
    fn sample(&self, step: usize, slot: usize, seed: u64, stage: Stage) -> Example {
        let h = (step as u64 * 1_000_003 + slot as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ seed;
        let h2 = h.rotate_left(29).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        let frame = stage == Stage::One || h2 % 100 < self.frame_share_percent;
        let from_loop =
            !frame && !self.looped.is_empty() && (h2 / 10_000) % 100 < LOOP_SHARE_PERCENT;
        let pool = if frame {
            self.frame
        } else if from_loop {
            self.looped
        } else {
            self.plan
        };
        let p = pool[(h % pool.len() as u64) as usize];
        let drop = !frame && (h2 / 100) % 100 < TEXT_ONLY_PERCENT;
        Example {
            features: match p.features {
                Some(i) if !drop => self.features[i].clone(),
                _ => Vec::new(),
            },
            goal: p
                .goal
                .and_then(|i| self.goals.get(i))
                .cloned()
                .unwrap_or_default(),
            prompt: p.prompt.clone(),
            answer: p.answer.clone(),
            follow: p.follow.clone(),
        }
    }
}

/// A PNG line plot of loss.csv (step on x, loss on y).
fn plot_loss(csv: &Path, png: &Path) -> Result<()> {
    let text = std::fs::read_to_string(csv)?;
    let points: Vec<(f64, f64)> = text
        .lines()
        .skip(1)
        .filter_map(|l| {
            let mut f = l.split(',');
            Some((f.next()?.parse().ok()?, f.next()?.parse().ok()?))
        })
        .collect();
    let (w, h, pad) = (640usize, 320usize, 20usize);
    let mut rgb = vec![255u8; w * h * 3];
    let max_x = points.iter().map(|p| p.0).fold(1.0, f64::max);
    let max_y = points.iter().map(|p| p.1).fold(1e-9, f64::max);
    let mut put = |x: usize, y: usize, c: [u8; 3]| {
        if x < w && y < h {
            rgb[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&c);
        }
    };
    for x in pad..w - pad {
        put(x, h - pad, [0, 0, 0]);
    }
    for y in pad..h - pad {
        put(pad, y, [0, 0, 0]);
    }
    for &(sx, sy) in &points {
        let x = pad + ((sx / max_x) * (w - 2 * pad) as f64) as usize;
        let y = h - pad - ((sy / max_y) * (h - 2 * pad) as f64) as usize;
        put(x, y, [200, 30, 30]);
        put(x, y.saturating_sub(1), [200, 30, 30]);
    }
    pictures::write_rgb(png, w, h, &rgb)
}

/// Static planning scores over a set of episodes.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct PlanScores {
    pub episodes: usize,
    /// The whole static plan is exactly the ground truth.
    pub hlp_accuracy: f64,
    /// The static plan names the task's object, destination, movable receptacle and lamp.
    pub parameters_accuracy: f64,
}

impl PlanScores {
    /// From (exact match, parameters named) per episode.
    fn of(hits: &[(bool, bool)]) -> PlanScores {
        let n = hits.len().max(1) as f64;
        PlanScores {
            episodes: hits.len(),
            hlp_accuracy: hits.iter().filter(|h| h.0).count() as f64 / n,
            parameters_accuracy: hits.iter().filter(|h| h.1).count() as f64 / n,
        }
    }
}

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
    fn of_episode(plans: &[String], truth: &str) -> ChoiceCeiling {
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

    fn mean(all: &[ChoiceCeiling]) -> ChoiceCeiling {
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

/// How `scene-llm plan` runs: static HLP, each episode's whole plan from the initial state,
/// completed steps fed back, no environment feedback; exact match against the ground truth.
pub struct PlanOptions<'a> {
    pub kind: PlannerKind,
    pub checkpoint: Option<&'a Path>,
    /// Which episodes (the same options as `eval`).
    pub selection: agent::eval::Selection,
    pub json: Option<&'a Path>,
    pub verbose: bool,
    /// Reworded goals: plan only their episodes, under both wordings.
    pub goals: Option<&'a Path>,
    /// Beams of the model's plan search (1: greedy).
    pub beam: usize,
    /// Plan from the simulator's "I saw" of the start frame instead of the model's own.
    pub true_description: bool,
    /// Decode only steps that keep to the goal parser's reading.
    pub goal_constraint: bool,
    /// Send each pickup's Navigation where the look-around showed the object resting
    /// (`planning::ground_pickups`; the scene-llm planner only).
    pub seen_places: bool,
}

/// One line of a reworded-goals file (`data/paraphrases/valid_seen.jsonl`).
#[derive(Clone, Debug, Deserialize)]
pub struct Rewording {
    pub task: String,
    pub repeat_idx: usize,
    pub paraphrase: String,
}

/// Read a reworded-goals file; errors name the file and the line.
pub fn read_rewordings(path: &Path) -> Result<Vec<Rewording>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let all = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str::<Rewording>(l).with_context(|| {
                format!(
                    "{} line {}: not a {{task, repeat_idx, paraphrase}} record",
                    path.display(),
                    i + 1
                )
            })
        })
        .collect::<Result<Vec<_>>>()?;
    anyhow::ensure!(!all.is_empty(), "{}: no reworded goals", path.display());
    Ok(all)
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

pub fn plan(statics: &StaticData, data: &Path, options: &PlanOptions) -> Result<()> {
    let PlanOptions {
        kind,
        checkpoint,
        selection,
        json,
        verbose,
        goals,
        beam,
        true_description,
        goal_constraint,
        seen_places,
    } = *options;
    if let Some(j) = json {
        agent::files::check_output_file(j, "--json")?;
    }
    let model = match kind {
        PlannerKind::SceneLlm | PlannerKind::TextOnly => {
            let dir = agent::data::checkpoint_or_bundled(checkpoint)?;
            let mut m = ModelPlanner::load(&dir, &statics.constants)?;
            m.set_keep_to_goal(goal_constraint);
            Some(m)
        }
        PlannerKind::Symbolic => None,
    };
    let recipe = model
        .as_ref()
        .map_or(TokenRecipe::PAPER, |m| m.trainer.state().tokens);
    let saw = model
        .as_ref()
        .map_or(SawFormat::Grounded, |m| m.trainer.state().saw);
    let rewordings = goals.map(read_rewordings).transpose()?;
    let mut records = read_records(data).with_context(|| format!("reading {}", data.display()))?;
    if let Some(r) = &rewordings {
        let wanted: std::collections::HashSet<&str> = r.iter().map(|w| w.task.as_str()).collect();
        let mut kept = Vec::new();
        for record in records {
            if wanted.contains(record.parse()?.task.as_str()) {
                kept.push(record);
            }
        }
        records = kept;
    }
    // The episodes chosen, as `eval` chooses them; only their trajectories are looked at.
    let trajectories = records
        .iter()
        .map(|r| r.parse().map(std::sync::Arc::new))
        .collect::<envs::Result<Vec<_>>>()?;
    let chosen: std::collections::HashSet<(String, usize)> = selection
        .select(envs::alfred::episodes(&trajectories, None))
        .iter()
        .map(|e| (e.trajectory.task.clone(), e.repeat_idx))
        .collect();
    anyhow::ensure!(
        !chosen.is_empty(),
        "no episodes to plan: {}{} selects none",
        data.display(),
        selection.flags()
    );
    let records: Vec<_> = records
        .into_iter()
        .zip(&trajectories)
        .filter(|(_, t)| {
            (0..t.turk_annotations.anns.len().max(1)).any(|k| chosen.contains(&(t.task.clone(), k)))
        })
        .map(|(r, _)| r)
        .collect();
    let inputs = inputs_of(records, statics, None, recipe, saw)?;
    // The start frame's "I saw": the model's own, as in the loop, or the ground truth's (an
    // upper bound: grounded texts name where the task's objects are).
    let descriptions: Vec<String> = match &model {
        Some(m) if !true_description => {
            let progress = bar(inputs.len(), "start frames described")?;
            let out = inputs
                .par_iter()
                .map(|e| {
                    progress.inc(1);
                    m.describe(&e.frames[0].0)
                })
                .collect::<Result<Vec<_>>>()?;
            progress.finish_and_clear();
            out
        }
        _ => inputs.iter().map(|e| e.description.clone()).collect(),
    };
    // (trajectory, annotation, the reworded goal when planning under it)
    let episodes: Vec<(usize, usize, Option<String>)> = match &rewordings {
        None => inputs
            .iter()
            .enumerate()
            .flat_map(|(i, e)| {
                (0..e.trajectory.turk_annotations.anns.len()).map(move |k| (i, k, None))
            })
            .filter(|(i, k, _)| chosen.contains(&(inputs[*i].trajectory.task.clone(), *k)))
            .collect(),
        Some(all) => {
            let index: BTreeMap<&str, usize> = inputs
                .iter()
                .enumerate()
                .map(|(i, e)| (e.trajectory.task.as_str(), i))
                .collect();
            let mut out = Vec::new();
            for w in all {
                let everything = selection == agent::eval::Selection::default();
                if !everything && !chosen.contains(&(w.task.clone(), w.repeat_idx)) {
                    continue;
                }
                let Some(&i) = index.get(w.task.as_str()) else {
                    bail!(
                        "{}: task {} is not in {}",
                        goals.map_or_else(String::new, |g| g.display().to_string()),
                        w.task,
                        data.display()
                    );
                };
                let anns = inputs[i].trajectory.turk_annotations.anns.len();
                anyhow::ensure!(
                    w.repeat_idx < anns,
                    "{}: {} has {anns} annotations, not repeat_idx {}",
                    goals.map_or_else(String::new, |g| g.display().to_string()),
                    w.task,
                    w.repeat_idx
                );
                out.push((i, w.repeat_idx, None));
                out.push((i, w.repeat_idx, Some(w.paraphrase.clone())));
            }
            out
        }
    };
    let progress = bar(episodes.len(), "episodes planned")?;
    // (task type, reworded, (exact match, parameters named))
    let results: Mutex<Vec<(String, bool, (bool, bool))>> = Mutex::new(Vec::new());
    let ceilings: Mutex<Vec<ChoiceCeiling>> = Mutex::new(Vec::new());
    // (reworded, the goal parser read every parameter)
    let parses: Mutex<Vec<(bool, bool)>> = Mutex::new(Vec::new());
    episodes
        .par_iter()
        .try_for_each(|(i, k, reworded)| -> Result<()> {
            let (i, k) = (*i, *k);
            let input = &inputs[i];
            let t = &input.trajectory;
            let goal = reworded
                .as_deref()
                .unwrap_or(&t.turk_annotations.anns[k].task_desc);
            let gt = ground_truth_plan(t, &statics.constants)?.to_plan_string();
            // The symbolic planner's first steps over every instance choice, for --verbose.
            let mut first_steps: BTreeMap<String, usize> = BTreeMap::new();
            let mut ceiling: Option<ChoiceCeiling> = None;
            let done: Vec<String> = match &model {
                Some(m) => {
                    let scene: &[f32] = match kind {
                        PlannerKind::SceneLlm => &input.scene,
                        _ => &[],
                    };
                    // Text-only reads nothing of the scene: no classes either.
                    let none = std::collections::BTreeSet::new();
                    let seen = match kind {
                        PlannerKind::SceneLlm => &input.seen,
                        _ => &none,
                    };
                    let mut plan = m
                        .static_plan_seeing(scene, seen, &descriptions[i], goal, beam)?
                        .0;
                    if kind == PlannerKind::SceneLlm && seen_places {
                        let goal_place = m.parse_goal(goal)?.map(|p| p.destination);
                        agent::planning::ground_pickups(
                            &mut plan,
                            goal_place.as_deref(),
                            &input.supports,
                        );
                    }
                    plan
                }
                None => {
                    let g = envs::alfred::Goal::from_trajectory(t)?;
                    let every: Vec<String> =
                        planner::symbolic::plans_of_every_choice(&g, &input.state)
                            .iter()
                            .map(envs::alfred::Plan::to_plan_string)
                            .collect();
                    for p in &every {
                        let first = p.split(", ").next().unwrap_or_default();
                        *first_steps.entry(first.to_string()).or_default() += 1;
                    }
                    let c = ChoiceCeiling::of_episode(&every, &gt);
                    ceilings
                        .lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner)
                        .push(c.clone());
                    ceiling = Some(c);
                    planner::symbolic::plan(&g, &input.state)
                        .map(|p| p.steps().map(ToString::to_string).collect())
                        .unwrap_or_default()
                }
            };
            let ok = plans_match(&done.join(", "), &gt);
            let named = t.pddl_params.as_ref().is_some_and(|p| {
                envs::alfred::parameters_named(
                    &done.join(", "),
                    t.task_type.as_deref().unwrap_or_default(),
                    p,
                )
                .all()
            });
            if verbose {
                progress.suspend(|| {
                    println!(
                        "{} {}#{k}: {}\n  predicted: {}\n  expected:  {gt}",
                        if ok { "OK  " } else { "MISS" },
                        t.task,
                        goal,
                        done.join(", ")
                    );
                    if let Some(Ok(Some(p))) = model.as_ref().map(|m| m.parse_goal(goal)) {
                        println!("  goal parse: {}", p.sentence());
                    }
                    // What the look-around showed each picked-up class resting on.
                    let mut picked: Vec<String> = done
                        .iter()
                        .filter_map(|s| agent::planning::parse_step(s))
                        .filter(|s| s.action == "PickupObject")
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
                    if let Some(c) = ceiling.as_ref().filter(|_| !first_steps.is_empty()) {
                        let counts: Vec<String> = first_steps
                            .iter()
                            .map(|(s, n)| format!("{s} ×{n}"))
                            .collect();
                        println!(
                            "  first step over every choice: {}; the most frequent plan's share \
                         {:.3}{}",
                            counts.join(", "),
                            c.best_guess_expected,
                            if c.any_matches > 0.0 {
                                ""
                            } else {
                                " (no choice gives the ground truth)"
                            }
                        );
                    }
                });
            }
            let task_type = t.task_type.clone().unwrap_or_default();
            if let (Some(m), Some(p)) = (&model, &t.pddl_params) {
                if let Some(parse) = m.parse_goal(goal)? {
                    let right = parse == GoalParse::from_params(&task_type, p);
                    parses
                        .lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner)
                        .push((reworded.is_some(), right));
                }
            }
            results
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .push((task_type, reworded.is_some(), (ok, named)));
            progress.inc(1);
            Ok(())
        })?;
    progress.finish_and_clear();
    let results = results
        .into_inner()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    // With reworded goals the headline figures are the reworded wording's.
    let headline = rewordings.is_some();
    let mut by: BTreeMap<String, Vec<(bool, bool)>> = BTreeMap::new();
    for (tt, _, hit) in results.iter().filter(|r| r.1 == headline) {
        by.entry(tt.clone()).or_default().push(*hit);
    }
    let all: Vec<(bool, bool)> = results
        .iter()
        .filter(|r| r.1 == headline)
        .map(|r| r.2)
        .collect();
    let hits = all.iter().filter(|h| h.0).count();
    let overall = PlanScores::of(&all);
    let parses: Vec<bool> = parses
        .into_inner()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .into_iter()
        .filter(|p| p.0 == headline)
        .map(|p| p.1)
        .collect();
    let goal_parse_accuracy = (!parses.is_empty())
        .then(|| parses.iter().filter(|&&r| r).count() as f64 / parses.len() as f64);
    let report = HlpReport {
        command: "plan".into(),
        episodes: overall.episodes,
        hlp_accuracy: overall.hlp_accuracy,
        parameters_accuracy: overall.parameters_accuracy,
        by_task_type: by
            .into_iter()
            .map(|(k, v)| (k, PlanScores::of(&v)))
            .collect(),
        planner: match kind {
            PlannerKind::SceneLlm => "scene-llm",
            PlannerKind::TextOnly => "text-only",
            PlannerKind::Symbolic => "symbolic",
        }
        .to_string(),
        checkpoint: match kind {
            PlannerKind::Symbolic => None,
            _ => Some(
                std::fs::canonicalize(agent::data::checkpoint_or_bundled(checkpoint)?)?
                    .display()
                    .to_string(),
            ),
        },
        beam,
        true_description,
        goal_constraint: model.as_ref().is_some_and(ModelPlanner::keeps_to_goal),
        seen_places: seen_places && kind == PlannerKind::SceneLlm,
        wording: match (&rewordings, &model) {
            (Some(all), model) => {
                let original: Vec<(bool, bool)> =
                    results.iter().filter(|r| !r.1).map(|r| r.2).collect();
                let mut report = WordingReport {
                    original: PlanScores::of(&original),
                    ..WordingReport::default()
                };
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
                Some(report)
            }
            _ => None,
        },
        choices: (kind == PlannerKind::Symbolic).then(|| {
            ChoiceCeiling::mean(
                &ceilings
                    .into_inner()
                    .unwrap_or_else(std::sync::PoisonError::into_inner),
            )
        }),
        goal_parse_accuracy,
    };
    println!(
        "static HLP: {hits}/{} = {:.2}%; parameters named: {:.2}%",
        report.episodes,
        100.0 * report.hlp_accuracy,
        100.0 * report.parameters_accuracy
    );
    if let Some(a) = report.goal_parse_accuracy {
        println!(
            "  the goal parser reads every parameter of {:.2}% of the goals",
            100.0 * a
        );
    }
    for (tt, s) in &report.by_task_type {
        println!(
            "  {tt}: HLP {:.2}%, parameters {:.2}% of {}",
            100.0 * s.hlp_accuracy,
            100.0 * s.parameters_accuracy,
            s.episodes
        );
    }
    if let Some(w) = &report.wording {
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
    if let Some(c) = &report.choices {
        println!(
            "over every instance choice: some choice matches {:.2}%; a uniform choice {:.2}%; \
             the most frequent plan {:.2}%; its expected share (the best guess under a uniform \
             choice) {:.2}%, {:.2}% where some choice matches",
            100.0 * c.any_matches,
            100.0 * c.uniform_choice,
            100.0 * c.most_frequent_matches,
            100.0 * c.best_guess_expected,
            100.0 * c.best_guess_expected_expressible
        );
    }
    if let Some(path) = json {
        agent::files::write_atomic(
            path,
            (serde_json::to_string_pretty(&report)? + "\n").as_bytes(),
        )?;
    }
    Ok(())
}

/// What `scene-llm describe` writes: the model's own "I saw" against the simulator's, on the
/// start frame and one other look-around frame of each trajectory.
#[derive(Serialize, Deserialize)]
pub struct SawReport {
    pub checkpoint: String,
    /// The format the checkpoint was trained on (the truth is written in it).
    pub saw: String,
    #[serde(flatten)]
    pub scores: SawScores,
}

pub fn describe_scores(
    statics: &StaticData,
    data: &Path,
    checkpoint: Option<&Path>,
    limit: Option<usize>,
    json: Option<&Path>,
    verbose: bool,
) -> Result<()> {
    let dir = agent::data::checkpoint_or_bundled(checkpoint)?;
    let model = ModelPlanner::load(&dir, &statics.constants)?;
    let state = model.trainer.state();
    let inputs = episode_inputs(data, statics, limit, state.tokens, state.saw)?;
    anyhow::ensure!(!inputs.is_empty(), "{}: no trajectories", data.display());
    let frames: Vec<(&Vec<f32>, &String)> = inputs
        .iter()
        .flat_map(|e| e.frames.iter().map(|(f, d)| (f, d)))
        .collect();
    let progress = bar(frames.len(), "frames described")?;
    let pairs = frames
        .par_iter()
        .map(|(features, truth)| {
            let own = model.describe(features)?;
            progress.inc(1);
            Ok((own, (*truth).clone()))
        })
        .collect::<Result<Vec<(String, String)>>>()?;
    progress.finish_and_clear();
    if verbose {
        for (own, truth) in &pairs {
            println!("model: {own}\ntruth: {truth}\n");
        }
    }
    let mut classes: Vec<String> = envs::classes::names().map(str::to_string).collect();
    classes.extend(["Floor", "Wall"].map(String::from));
    let reader = SawReader::new(classes.iter().map(String::as_str));
    let report = SawReport {
        checkpoint: dir.display().to_string(),
        saw: state.saw.name().to_string(),
        scores: SawScores::of(&reader, &pairs),
    };
    let s = &report.scores;
    println!(
        "\"I saw\" on {} frames ({} texts): object precision {:.3}, recall {:.3}, support \
         accuracy {}, exact {:.3}",
        s.frames,
        report.saw,
        s.object_precision,
        s.object_recall,
        s.support_accuracy.map_or_else(
            || "n/a (no object both texts name has a support)".to_string(),
            |a| format!("{a:.3}")
        ),
        s.exact
    );
    if let Some(path) = json {
        agent::files::write_atomic(
            path,
            (serde_json::to_string_pretty(&report)? + "\n").as_bytes(),
        )
        .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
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
