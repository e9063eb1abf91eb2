//! `scene-llm train`: stage 1 (the projection on frame–language pairs) or stage 2 (the LLM too)
//! on data `planner::data` prepares; resumes where OUT holds a checkpoint.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use envs::Simulator;
use planner::backbone::BackboneSpec;
use planner::data::batch::Pools;
use planner::data::{PlanningPair, Source, TrainingSet};
use planner::model::SceneLlmModel;
use planner::model::{LlamaConfig, LoraConfig};
use planner::saw::SawFormat;
use planner::tokens::TokenRecipe;
use planner::train::{Example, Stage, TrainConfig, Trainer};
use planner::vocab;

use agent::data::StaticData;

/// `train --lr` of a new run.
pub const DEFAULT_LR: f64 = 1e-3;

/// Examples of the held-out trajectories (`planner::data::batch::held_out`) whose mean loss
/// each checkpoint records in OUT/valid.csv: a quarter frame pairs in stage 2.
const VALID_EXAMPLES: usize = 32;

/// LoRA rank of stage 2 on a pretrained backbone unless `--lora-rank` says otherwise.
const DEFAULT_LORA_RANK: usize = 8;

/// `scene-llm train`.
#[derive(clap::Args)]
pub struct TrainArgs {
    /// Training trajectories (e.g. ../shared/alfred/train.jsonl.gz).
    #[arg(long)]
    data: PathBuf,
    /// Checkpoint folder: weights, optimiser, tokenizer, pairs.jsonl, loss.csv, loss.png.
    #[arg(long)]
    out: PathBuf,
    /// 1: the projection only, on frame–language pairs; 2: everything, on plans and pairs.
    #[arg(long, default_value_t = 2)]
    stage: u8,
    /// Length of the schedule (warm-up 5%, cosine decay); a resumed run goes on to it.
    #[arg(long, default_value_t = 2000)]
    steps: usize,
    /// Examples per step.
    #[arg(long, default_value_t = 8)]
    batch: usize,
    /// Examples per forward and backward pass (default: the whole batch): a step's gradients
    /// are summed over its passes, so the step is the same and the memory of the longest
    /// sequences falls with the pass (SmolLM2 at batch 8 in one pass outgrew 24 GB).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    micro_batch: Option<u64>,
    /// Peak learning rate (AdamW; default 1e-3). A resumed run keeps the one it ran with
    /// unless this changes it.
    #[arg(long = "lr", value_name = "LR")]
    learning_rate: Option<f64>,
    /// Seed of the initial weights and of the batches drawn at each step.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Use only the first N trajectories (the file is sorted by task type: a small N is one
    /// type).
    #[arg(long)]
    limit: Option<usize>,
    /// Use N trajectories stratified by task type (each type's share of the file, after
    /// --limit), drawn by --seed: the draw `eval --sample` makes.
    #[arg(long)]
    sample: Option<usize>,
    /// Save a checkpoint every N steps (at least 1), and record the mean loss of the held-out
    /// trajectories' pairs (one in 50, never trained on) in OUT/valid.csv.
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(1..))]
    checkpoint_every: u64,
    /// Start from this checkpoint's weights (stage 2 after stage 1).
    #[arg(long)]
    init: Option<PathBuf>,
    /// Stop at this step, short of the schedule's --steps (resume later to go on).
    #[arg(long)]
    until: Option<usize>,
    /// How the 3D tokens are made (recorded in the checkpoint).
    #[arg(long, value_enum, default_value = "paper")]
    tokens: TokensArg,
    /// Read the goal as goal tokens: the frozen MiniLM encoder's state of every WordPiece
    /// token (data/encoder), projected like the 3D tokens, instead of the decoder's words.
    #[arg(long)]
    goal_tokens: bool,
    /// The "I saw" texts to train on (recorded in the checkpoint): grounded names each
    /// object's support and state.
    #[arg(long, value_enum, default_value = "grounded")]
    saw: SawArg,
    /// Add up to N of the loop's own queries per train trajectory (the expert replayed,
    /// the memory and frame at each step's start, a Navigation asked again mid-walk) and
    /// give them 30% of the planning slots of a batch.
    #[arg(long, default_value_t = 0)]
    loop_steps: usize,
    /// Add up to N more frame–language pairs per train trajectory: the frame after each
    /// of the expert's interactions (new states: open, sliced, in the hand), then more
    /// look-around frames (beside the two every trajectory gives).
    #[arg(long, default_value_t = 0)]
    frame_steps: usize,
    /// Percent of a stage-2 batch given to frame–language pairs.
    #[arg(long, default_value_t = 15, value_parser = clap::value_parser!(u64).range(1..100))]
    frame_share: u64,
    /// Fit the goal parser (small heads over the goal tokens' states naming the task type,
    /// object, destination and movable receptacle) and write its sentence into every
    /// planning prompt (` Goal: put a hot apple in the fridge.`); needs --goal-tokens.
    #[arg(long, requires = "goal_tokens")]
    goal_parse: bool,
    #[command(flatten)]
    backbone: BackboneArgs,
}

/// The 3D-token recipes `train` offers.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum TokensArg {
    /// The paper's 0.18 m grid; every class once and what it rests on, then by points.
    Paper,
    /// A 0.5 m grid, the voxels with most points (the earlier bundled checkpoints).
    Coarse,
}

/// The "I saw" formats `train` offers.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum SawArg {
    /// Class, direction, distance (the earlier bundled checkpoints).
    Plain,
    /// Also what each object rests on or is inside, and its state.
    Grounded,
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
    /// A new projection on a pretrained backbone: words starts each class's voxels on the
    /// LLM's embedding of the class's name (`planner::model::word_init`); random is the small
    /// random draw (from which SmolLM2's 3D tokens collapsed to nearly one vector).
    #[arg(long, value_enum, default_value = "words")]
    pub projection_init: ProjectionInit,
}

/// How a new projection on a pretrained backbone starts.
#[derive(Clone, Copy, Debug, PartialEq, clap::ValueEnum)]
pub enum ProjectionInit {
    Words,
    Random,
}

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
            return Ok(trainer.model_mut().fine_tune_whole()?);
        }
        let rank = match (self.lora_rank, &trainer.card().lora) {
            (Some(rank), _) => usize::try_from(rank)?,
            (None, Some(_)) => return Ok(()),
            (None, None) if !trainer.card().saves_llm() => DEFAULT_LORA_RANK,
            (None, None) => return Ok(()),
        };
        Ok(trainer.model_mut().attach_lora(self.lora(rank), seed)?)
    }
}

impl TrainArgs {
    pub fn run(self, data_dir: Option<&Path>) -> Result<()> {
        let statics = StaticData::load(&super::data_dir(data_dir)?)?;
        train(&statics, &self)
    }

    fn token_recipe(&self) -> TokenRecipe {
        match self.tokens {
            TokensArg::Paper => TokenRecipe::PAPER,
            TokensArg::Coarse => TokenRecipe::COARSE,
        }
    }

    fn saw_format(&self) -> SawFormat {
        match self.saw {
            SawArg::Plain => SawFormat::Plain,
            SawArg::Grounded => SawFormat::Grounded,
        }
    }

    fn stage(&self) -> Result<Stage> {
        match self.stage {
            1 => Ok(Stage::One),
            2 => Ok(Stage::Two),
            s => bail!("--stage must be 1 or 2, got {s}"),
        }
    }

    /// The schedule: a resumed run of the same stage keeps its peak unless --lr changes it (a
    /// lower schedule that keeps the optimiser's moments: scripts/train_bundled.sh's third
    /// phase), which is said aloud; a new stage starts its own.
    fn config(&self, stage: Stage) -> Result<TrainConfig> {
        let stored = if planner::checkpoint::exists(&self.out) {
            Some(planner::checkpoint::read_state(&self.out)?.train).filter(|t| t.stage == stage)
        } else {
            None
        };
        let learning_rate = match (stored.map(|t| t.learning_rate), self.learning_rate) {
            (Some(stored), Some(lr)) if lr != stored => {
                eprintln!(
                    "{}: resuming with the peak learning rate {lr} (--lr) instead of the {stored} \
                     it ran with",
                    self.out.display()
                );
                lr
            }
            (Some(stored), _) => stored,
            (None, lr) => lr.unwrap_or(DEFAULT_LR),
        };
        Ok(TrainConfig {
            stage,
            learning_rate,
            warmup_steps: (self.steps / 20).max(1),
            total_steps: self.steps,
            clip_norm: 1.0,
            weight_decay: 0.01,
        })
    }
}

fn train(statics: &StaticData, args: &TrainArgs) -> Result<()> {
    agent::files::check_output_dir(&args.out, "--out")?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let stage = args.stage()?;
    let config = args.config(stage)?;
    let dim = agent::planning::tokenizer_3d(args.token_recipe())?.feature_dim();
    let resumed = planner::checkpoint::exists(&args.out);
    let sim = Simulator::new(statics.layouts.clone(), statics.constants.clone());
    let source = Source {
        data: &args.data,
        limit: args.limit,
        sample: args.sample.map(|n| (n, args.seed)),
        tokens: args.token_recipe(),
        saw: args.saw_format(),
        out: &args.out,
    };
    let extras = planner::data::Extras {
        loop_steps: args.loop_steps,
        frame_steps: args.frame_steps,
        goal_tokens: args.goal_tokens,
        goal_parse: args.goal_parse,
    };
    let set = planner::data::training_set(
        &source,
        &sim,
        &statics.constants,
        extras,
        resumed,
        args.init.as_deref(),
    )?;
    let mean_tokens = set.features.iter().map(|f| f.len() / dim).sum::<usize>() as f64
        / set.features.len().max(1) as f64;
    eprintln!(
        "{} pairs, {} feature blocks of {mean_tokens:.1} tokens on average",
        set.pairs.len(),
        set.features.len()
    );
    let pools = Pools::new(&set.pairs, &set.features, &set.goals, args.frame_share);
    let (plans, frames) = match stage {
        Stage::One => (0, VALID_EXAMPLES),
        Stage::Two => (VALID_EXAMPLES - VALID_EXAMPLES / 4, VALID_EXAMPLES / 4),
    };
    let valid = Pools::validation(&set.pairs, &set.features, &set.goals, plans, frames);
    anyhow::ensure!(
        !pools.plan.is_empty() && !pools.frame.is_empty(),
        "no planning or frame pairs from {}",
        args.data.display()
    );
    let mut trainer = trainer_for(statics, args, &set, config, dim, resumed)?;
    args.backbone.prepare(&mut trainer, stage, args.seed)?;
    trainer.set_micro_batch(args.micro_batch.map(usize::try_from).transpose()?);
    record_model_card(&mut trainer, args, resumed)?;
    write_saw_draft(&trainer, args, &pools)?;
    run_steps(&mut trainer, args, &pools, &valid, stage)
}

/// The n-gram draft of the "I saw" texts (`planner::saw_draft`), counted on the frame pairs'
/// answers as training spells them, written beside the checkpoint once.
fn write_saw_draft(trainer: &Trainer, args: &TrainArgs, pools: &Pools) -> Result<()> {
    let path = args.out.join(planner::saw_draft::FILE);
    if path.exists() {
        return Ok(());
    }
    let draft = planner::saw_draft::SawDraft::of_pairs(
        trainer.model().tokenizer(),
        pools.frame.iter().copied(),
    )?;
    draft.save(&path)?;
    eprintln!("{}: {} contexts", path.display(), draft.len());
    Ok(())
}

/// The trainer to go on with: OUT's checkpoint, `--init`'s weights, a pretrained backbone,
/// or a new tiny decoder over the words of the pairs and of every step.
fn trainer_for(
    statics: &StaticData,
    args: &TrainArgs,
    set: &TrainingSet,
    config: TrainConfig,
    dim: usize,
    resumed: bool,
) -> Result<Trainer> {
    let trainer = if resumed {
        let t = Trainer::resume(&args.out, Some(config))?;
        eprintln!("resuming {} at step {}", args.out.display(), t.step_count());
        t
    } else if let Some(init) = &args.init {
        let model =
            SceneLlmModel::load(init).with_context(|| format!("loading {}", init.display()))?;
        Trainer::on(model, config)
    } else if let Some(spec) = args
        .backbone
        .backbone
        .as_ref()
        .filter(|s| **s != BackboneSpec::Tiny)
    {
        let backbone = spec.resolve()?;
        eprintln!("loading {}", backbone.name());
        let mut trainer = Trainer::pretrained(backbone, dim, config, args.seed)?;
        if args.backbone.projection_init == ProjectionInit::Words {
            let table = planner::SemanticTable::load(&envs::bundled::SEMANTIC.require()?)?;
            let (rank, error) = trainer.model_mut().align_projection_to_words(&table)?;
            eprintln!(
                "projection started on the words of {} classes, rank {rank} (worst relative \
                 error {error:.4})",
                table.names.len()
            );
        }
        trainer
    } else {
        let tokenizer =
            vocab::word_level_tokenizer(corpus(statics, &set.pairs).iter().map(String::as_str), 1)?;
        let model = LlamaConfig::tiny(tokenizer.get_vocab_size(true));
        Trainer::new(model, dim, tokenizer, config, args.seed)?
    };
    if let Some(spec) = &args.backbone.backbone {
        anyhow::ensure!(
            trainer.card().backbone.is(spec),
            "{} is built on {}, not {spec:?} (--backbone); a new backbone needs a new --out",
            if resumed {
                planner::checkpoint::files(&args.out)?.join("state.json")
            } else {
                args.init.clone().unwrap_or_default()
            }
            .display(),
            trainer.card().backbone.name()
        );
    }
    Ok(trainer)
}

/// The tiny decoder's words: every prompt and answer of the pairs, and every step spoken.
fn corpus(statics: &StaticData, pairs: &[PlanningPair]) -> Vec<String> {
    let words = agent::planning::step_words(&statics.constants);
    let steps = agent::planning::grammar_steps(&statics.constants)
        .into_iter()
        .map(|s| words.speak(&s));
    pairs
        .iter()
        .flat_map(|p| {
            [p.prompt.clone(), p.answer.clone()]
                .into_iter()
                .chain(p.follow.iter().flat_map(|(q, a)| [q.clone(), a.clone()]))
        })
        .chain(steps)
        .collect()
}

/// Records in the checkpoint how its inputs are made (3D tokens, "I saw", goal tokens, goal
/// parser); a resumed run must ask for what it was trained on.
fn record_model_card(trainer: &mut Trainer, args: &TrainArgs, resumed: bool) -> Result<()> {
    let state_file = planner::checkpoint::files(&args.out)?.join("state.json");
    let (tokens, saw) = (args.token_recipe(), args.saw_format());
    if resumed {
        let card = trainer.card();
        anyhow::ensure!(
            card.tokens == tokens,
            "{} was trained on {} 3D tokens, not the {} asked for (--tokens)",
            state_file.display(),
            card.tokens.name(),
            tokens.name()
        );
        anyhow::ensure!(
            card.saw == saw,
            "{} was trained on {} \"I saw\" texts, not the {} asked for (--saw)",
            state_file.display(),
            card.saw.name(),
            saw.name()
        );
    }
    trainer.model_mut().set_token_recipe(tokens);
    trainer.model_mut().set_saw_format(saw);
    // A new run may start reading goal tokens (a fresh projection); a resumed one keeps what
    // it was trained on.
    if args.goal_tokens && !resumed {
        trainer
            .model_mut()
            .enable_goal_tokens(planner::text_encoder::GOAL_DIM, args.seed)?;
    }
    let reads_tokens = trainer.card().goal_dim > 0;
    anyhow::ensure!(
        reads_tokens == args.goal_tokens,
        "{} reads the goal as {}; pass --goal-tokens {}",
        args.out.display(),
        if reads_tokens { "goal tokens" } else { "words" },
        if args.goal_tokens {
            "only to a run that started with it"
        } else {
            "to go on"
        }
    );
    if resumed {
        let parsed = trainer.card().goal_parse;
        anyhow::ensure!(
            parsed == args.goal_parse,
            "{} was trained {} the goal parser's sentence; {}",
            state_file.display(),
            if parsed { "with" } else { "without" },
            if parsed {
                "pass --goal-parse to go on"
            } else {
                "--goal-parse only starts with a new run"
            }
        );
    }
    trainer.model_mut().set_goal_parse(args.goal_parse);
    Ok(())
}

/// loss.csv kept to the complete rows up to the checkpoint (rows written after it, before a
/// kill, are redone; a row cut short is dropped), opened for appending.
fn loss_log(path: &Path, step: usize) -> Result<std::fs::File> {
    let mut text = String::from("step,loss,learning_rate\n");
    if path.exists() {
        let old =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        for row in old.lines() {
            let fields: Vec<&str> = row.split(',').collect();
            let at = fields.first().and_then(|s| s.parse::<usize>().ok());
            if fields.len() == 3
                && fields[2].parse::<f64>().is_ok()
                && at.is_some_and(|s| s <= step)
            {
                text.push_str(row);
                text.push('\n');
            }
        }
    }
    agent::files::write_atomic(path, text.as_bytes())?;
    std::fs::OpenOptions::new()
        .append(true)
        .open(path)
        .with_context(|| format!("appending to {}", path.display()))
}

/// The training steps up to `--until` (or the schedule's end), a checkpoint every
/// `--checkpoint-every` steps, at the end and on Ctrl-C.
fn run_steps(
    trainer: &mut Trainer,
    args: &TrainArgs,
    pools: &Pools<'_>,
    valid: &[Example],
    stage: Stage,
) -> Result<()> {
    let log_path = args.out.join("loss.csv");
    let mut log = loss_log(&log_path, trainer.step_count())?;
    let progress = planner::progress::bar(args.steps, "steps");
    progress.set_position(trainer.step_count() as u64);
    let last = args.until.unwrap_or(args.steps).min(args.steps);
    let start = trainer.step_count();
    let every = usize::try_from(args.checkpoint_every)?;
    agent::interrupt::install()?;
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
            trainer.schedule().learning_rate_at(step)
        )?;
        log.flush()?;
        progress.set_message(format!("loss {loss:.3}"));
        progress.inc(1);
        let stop = agent::interrupt::requested();
        if (step + 1).is_multiple_of(every) || step + 1 == last || stop {
            trainer.save(&args.out)?;
            if !valid.is_empty() && !stop {
                let loss = trainer.mean_loss(valid, args.batch)?;
                record_validation(&args.out.join("valid.csv"), step + 1, loss)?;
                progress.println(format!("step {}: validation loss {loss:.4}", step + 1));
            }
            agent::loss_chart::write(&args.out)?;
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

/// Appends `step,loss` to the validation log (a header first in a new file); a resumed run
/// goes on appending.
fn record_validation(path: &Path, step: usize, loss: f32) -> Result<()> {
    let new = !path.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    if new {
        writeln!(f, "step,loss")?;
    }
    writeln!(f, "{step},{loss}")?;
    f.flush()?;
    Ok(())
}
