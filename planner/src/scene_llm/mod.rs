//! Scene-LLM at inference: one type holding the checkpoint, its goal reader and its step
//! grammar, with the entry points the agent and the static planner ask: the "I saw" of a
//! frame ([`SceneLlm::describe`]), the next step of a [`Query`], the search for another place,
//! a whole static plan and a plan's score.
//!
//! - [`decode`]: prompts to embeddings, the KV-cached forward pass, greedy text and steps.
//! - [`goal`]: the goal's tokens, the parser's reading and the steps it allows, cached.
//! - [`steps`]: the loop's queries (next step, another place, a choice among steps) and the
//!   seen-places rule.
//! - [`plan`]: whole static plans by beam search, and teacher-forced plan scores.

mod decode;
mod goal;
mod plan;
mod steps;
#[cfg(test)]
mod tests;

use std::collections::{BTreeSet, HashMap};
use std::path::Path;

use envs::alfred::Constants;

use crate::decode::{StepGrammar, StepMask};
use crate::error::{InContext, PlannerError, Result};
use crate::goal_parse::{GoalParse, GoalParser, ReadGoal};
use crate::goal_steps::StepFilter;
use crate::model::{ModelCard, RowDecoder, RowFormat, SceneLlmModel};
use crate::prompt::{StepWords, STEP_END};
use crate::saw_draft::SawDraft;
use crate::step_classes::{grammar_steps, places, step_classes, step_words};
use crate::supports::{Places, Supports};
use crate::text_encoder::TextEncoder;
use crate::tokens::Tokenizer3d;
use crate::vocab;

use goal::GoalEntry;
pub use plan::MAX_PLAN_STEPS;
pub use steps::{ground_pickups, place_for_pickup};

/// One planning query: what the model reads to choose a step.
#[derive(Clone, Copy)]
pub struct Query<'a> {
    /// Scene tokens (empty: the text-only ablation).
    pub scene: &'a [f32],
    /// The object classes the frames have shown: the goal constraint lets the scene widen a
    /// parse (`StepFilter::in_scene`).
    pub seen: &'a BTreeSet<String>,
    /// What the frames have shown objects resting on: with it, a Navigation the model would
    /// follow with a pickup goes where such an object was seen ([`place_for_pickup`]).
    pub supports: Option<&'a Supports>,
    /// The "I saw" of the current frame.
    pub description: &'a str,
    pub goal: &'a str,
    /// The steps completed, as plans write them (static plans start with none).
    pub done: &'a [String],
}

/// No classes seen.
static NOTHING_SEEN: BTreeSet<String> = BTreeSet::new();

impl<'a> Query<'a> {
    /// A query that has seen nothing, knows no supports and has done no step.
    pub fn new(scene: &'a [f32], description: &'a str, goal: &'a str) -> Query<'a> {
        Query {
            scene,
            seen: &NOTHING_SEEN,
            supports: None,
            description,
            goal,
            done: &[],
        }
    }

    /// The same query after `done`.
    pub fn after(self, done: &'a [String]) -> Query<'a> {
        Query { done, ..self }
    }

    /// The same query where the frames have shown `seen`.
    pub fn seeing(self, seen: &'a BTreeSet<String>) -> Query<'a> {
        Query { seen, ..self }
    }
}

/// Scene-LLM at inference: a trained checkpoint (projection, language model, tokenizer and
/// its model card), the goal encoder and parser it reads the goal with, and the step grammar
/// its answers are decoded under.
pub struct SceneLlm {
    model: SceneLlmModel,
    /// The decoder as plain rows (f32, or quantised copies for one-token passes), where
    /// decoding reads rows (`tiny`'s default): every query's passes run on it instead of
    /// candle's graph.
    rows: Option<RowDecoder>,
    /// The frozen goal encoder, for a checkpoint that reads the goal as goal tokens (or the
    /// one of a [`GoalReader`] it borrows: its prompts then hold no goal tokens).
    goal_encoder: Option<TextEncoder>,
    /// The goal parser whose sentence its planning prompts hold, when it was trained so.
    goal_parser: Option<GoalParser>,
    /// Goal tokens (and the parser's reading) of the goals seen lately: an episode asks with
    /// one goal at every step.
    goal_cache: std::sync::Mutex<HashMap<String, GoalEntry>>,
    /// Decode only steps that keep to the goal parser's reading (`crate::goal_steps`).
    keep_to_goal: bool,
    /// The masks of the filters met lately (a filter widened by the scene is met again at
    /// every later step of its episode).
    masks: std::sync::Mutex<HashMap<StepFilter, std::sync::Arc<StepMask>>>,
    grammar: StepGrammar,
    words: StepWords,
    /// The receptacle and lamp classes as steps name them (lower-case): the places another
    /// Navigation may look for an object ([`SceneLlm::next_navigation`]). Not the movable
    /// receptacles: ALFRED's plans walk to a pot or a mug only for that pot or mug itself,
    /// never to find something else in it (a potato looked for in a mug, a pot taken for the
    /// pan that is in the fridge).
    places: BTreeSet<String>,
    /// The token that closes a step ([`STEP_END`]).
    step_end: u32,
    /// The classes a seen object may rest on.
    support_classes: Places,
    /// The n-gram guesses that let one pass check several "I saw" tokens (the checkpoint's
    /// [`crate::saw_draft::FILE`]; none: one token a pass).
    draft: Option<SawDraft>,
    /// The tokens that hold the "; " between an "I saw"'s items, sorted.
    item_ends: Vec<u32>,
    /// The 3D tokenizer (its semantic table read once, at load: a missing table is a setup
    /// error, not every episode's).
    tokens: Tokenizer3d,
}

/// How a loaded checkpoint runs its passes (`SCENE_LLM_DECODE`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Decoding {
    /// Plain rows ([`RowDecoder`]): f32 weights (`f32`, the default for `tiny`), or
    /// quantised copies for short passes (`rows_q8_0`, the default for a pretrained backbone;
    /// `rows_q4_0`; `rows_q4_1`, a Q4_1 GGUF's own blocks with the adapter beside, exact to the
    /// base and fastest a token, but slower in the loop than q8_0; prompts keep f32 gemm;
    /// BENCHMARKS.md "The row decoder for SmolLM2", "SmolLM2 on the 140, and Q4_1 rows").
    Rows(Option<RowFormat>),
    /// Candle's graph, decoding with f32 weights (`graph`: the path before the row decoder,
    /// kept to compare against) or quantised copies (`q8_0`, `q4_0`, `q4_1`; BENCHMARKS.md
    /// "Inference speed").
    Graph(Option<candle_core::quantized::GgmlDType>),
}

/// The decoding `SCENE_LLM_DECODE` asks for, else the default for the backbone.
pub fn decoding(pretrained: bool) -> Result<Decoding> {
    use candle_core::quantized::GgmlDType;
    let asked = std::env::var("SCENE_LLM_DECODE").ok();
    Ok(match asked.as_deref() {
        None | Some("") if pretrained => Decoding::Rows(Some(RowFormat::Q8_0)),
        None | Some("") | Some("f32") => Decoding::Rows(None),
        Some("rows_q8_0") => Decoding::Rows(Some(RowFormat::Q8_0)),
        Some("rows_q4_0") => Decoding::Rows(Some(RowFormat::Q4_0)),
        Some("rows_q4_1") => Decoding::Rows(Some(RowFormat::Q4_1)),
        Some("graph") => Decoding::Graph(None),
        Some("q8_0") => Decoding::Graph(Some(GgmlDType::Q8_0)),
        Some("q4_0") => Decoding::Graph(Some(GgmlDType::Q4_0)),
        Some("q4_1") => Decoding::Graph(Some(GgmlDType::Q4_1)),
        Some(other) => {
            return Err(PlannerError::Invalid(format!(
                "SCENE_LLM_DECODE is {other:?}; use f32, rows_q8_0, rows_q4_0, rows_q4_1, graph, q8_0, q4_0 or q4_1"
            )))
        }
    })
}

/// The tokens of `tokenizer` that hold a ";", sorted: each ends an "I saw" item.
pub(super) fn item_ends(tokenizer: &tokenizers::Tokenizer) -> Vec<u32> {
    let mut ids: Vec<u32> = tokenizer
        .get_vocab(true)
        .into_iter()
        .filter(|(t, _)| t.contains(';'))
        .map(|(_, id)| id)
        .collect();
    ids.sort_unstable();
    ids
}

/// Another checkpoint's goal encoder and parser, for a model trained without one: decoding
/// keeps to its reading (the goal constraint) while the prompt stays as the model was trained.
pub struct GoalReader {
    encoder: TextEncoder,
    parser: GoalParser,
    dir: std::path::PathBuf,
}

impl GoalReader {
    /// The goal encoder and parser of the checkpoint in `dir` (the bundled `data/model` has
    /// both).
    pub fn load(dir: &Path) -> Result<GoalReader> {
        let card = crate::checkpoint::read_state(dir)
            .in_context(|| format!("reading the goal parser's checkpoint {}", dir.display()))?
            .card;
        match goal_reader(dir, &card)? {
            (Some(encoder), Some(parser)) => Ok(GoalReader {
                encoder,
                parser,
                dir: dir.to_path_buf(),
            }),
            _ => Err(PlannerError::data(
                &dir.join("state.json"),
                "this checkpoint has no goal parser to read goals with (goal_parse is not set)",
            )),
        }
    }
}

/// The goal encoder and parser a checkpoint reads the goal with (the encoder its folder
/// holds, else the bundled one), checked against its model card.
fn goal_reader(dir: &Path, card: &ModelCard) -> Result<(Option<TextEncoder>, Option<GoalParser>)> {
    let state_file = dir.join("state.json");
    let encoder = if card.goal_dim > 0 {
        let own = dir.join("encoder");
        let at = if own.exists() {
            own
        } else {
            envs::bundled::ENCODER.require()?
        };
        let encoder = TextEncoder::load(&at)
            .in_context(|| format!("loading the goal encoder {}", at.display()))?;
        if encoder.dim() != card.goal_dim {
            return Err(PlannerError::data(
                &state_file,
                format!(
                    "goal tokens of width {}, but the encoder {} gives {}",
                    card.goal_dim,
                    at.display(),
                    encoder.dim()
                ),
            ));
        }
        Some(encoder)
    } else {
        None
    };
    if !card.goal_parse {
        return Ok((encoder, None));
    }
    if encoder.is_none() {
        return Err(PlannerError::data(
            &state_file,
            "goal_parse is set but the model reads no goal tokens",
        ));
    }
    let parser = GoalParser::load(dir)
        .in_context(|| format!("loading the goal parser of {}", dir.display()))?;
    Ok((encoder, Some(parser)))
}

/// Goals whose tokens are kept at once.
pub(super) const GOAL_CACHE: usize = 64;

impl SceneLlm {
    pub fn load(dir: &Path, constants: &Constants) -> Result<SceneLlm> {
        let pretrained = crate::checkpoint::read_state(dir)
            .in_context(|| format!("loading {}", dir.display()))?
            .card
            .backbone
            .is_pretrained();
        SceneLlm::load_decoding(dir, constants, decoding(pretrained)?)
    }

    /// [`SceneLlm::load`] with its passes run as `decoding` says.
    pub fn load_decoding(
        dir: &Path,
        constants: &Constants,
        decoding: Decoding,
    ) -> Result<SceneLlm> {
        let model = SceneLlmModel::load(dir).in_context(|| format!("loading {}", dir.display()))?;
        // The rows take the adapter before it is merged: Q4_1 keeps it beside the base.
        let rows = match decoding {
            Decoding::Rows(format) => {
                let mut rows = model.llama.row_decoder()?;
                if let Some(format) = format {
                    rows.quantize(format)
                        .in_context(|| format!("quantising {} for decoding", dir.display()))?;
                }
                Some(rows)
            }
            Decoding::Graph(_) => None,
        };
        // LoRA folded into the base: the graph runs one matmul per projection.
        let mut model = model
            .merged()
            .in_context(|| format!("loading {}", dir.display()))?;
        if let Decoding::Graph(weights) = decoding {
            model
                .llama
                .quantize_decoding(weights)
                .in_context(|| format!("quantising {} for decoding", dir.display()))?;
        }
        let words = step_words(constants);
        let step_end = model.tokenizer().token_to_id(STEP_END).ok_or_else(|| {
            PlannerError::data(
                &dir.join("tokenizer.json"),
                format!("the tokenizer has no {STEP_END:?} token to close a step"),
            )
        })?;
        let grammar = StepGrammar::new(grammar_steps(constants), step_end, |s| {
            vocab::encode(model.tokenizer(), &words.speak(s))
        })
        .in_context(|| format!("the step grammar of {}", dir.display()))?;
        let (goal_encoder, goal_parser) = goal_reader(dir, model.card())?;
        let tokens = crate::tokens::bundled(model.card().tokens)?;
        let draft_file = dir.join(crate::saw_draft::FILE);
        let draft = if draft_file.exists() {
            Some(SawDraft::load(
                &draft_file,
                model.tokenizer().get_vocab_size(true),
            )?)
        } else {
            None
        };
        Ok(SceneLlm {
            draft,
            item_ends: item_ends(model.tokenizer()),
            tokens,
            model,
            rows,
            goal_encoder,
            goal_parser,
            goal_cache: std::sync::Mutex::new(HashMap::new()),
            keep_to_goal: true,
            masks: std::sync::Mutex::new(HashMap::new()),
            grammar,
            words,
            // A look_at goal's lamp is a place too: its toggle failing where the plan went
            // (no desk lamp in sight) sends the agent to another lamp.
            places: step_classes(constants)
                .1
                .iter()
                .filter(|r| !constants.movable_receptacles.contains(r))
                .map(|r| r.to_lowercase())
                .chain(["desklamp", "floorlamp"].map(String::from))
                .collect(),
            step_end,
            support_classes: places(constants),
        })
    }
    /// Keeps decoding to `reader`'s reading of each goal, for a checkpoint that has no goal
    /// parser of its own; its prompts are unchanged (no goal tokens, no parser's sentence).
    pub fn borrow_goal_reader(&mut self, reader: GoalReader) -> Result<()> {
        if self.goal_encoder.is_some() {
            return Err(PlannerError::Invalid(format!(
                "this checkpoint reads goals with its own encoder{}; {}'s parser would read \
                 other token states",
                if self.goal_parser.is_some() {
                    " and parser"
                } else {
                    ""
                },
                reader.dir.display()
            )));
        }
        self.goal_encoder = Some(reader.encoder);
        self.goal_parser = Some(reader.parser);
        envs::sync::lock(&self.goal_cache).clear();
        envs::sync::lock(&self.masks).clear();
        Ok(())
    }

    /// Whether the prompts hold goal tokens (the model card's), not only a borrowed reader's
    /// encoder.
    fn reads_goal_tokens(&self) -> bool {
        self.model.card().goal_dim > 0
    }

    /// How many of `text`'s words the checkpoint's tokenizer cannot spell (its unknown token):
    /// the goal encoder's WordPiece when the goal is read as goal tokens.
    pub fn unknown_words(&self, text: &str) -> Result<usize> {
        if let Some(e) = self
            .goal_encoder
            .as_ref()
            .filter(|_| self.reads_goal_tokens())
        {
            return e.unknown_words(text);
        }
        let tokenizer = self.model.tokenizer();
        let unk = ["<unk>", "[UNK]", "<|unk|>"]
            .iter()
            .filter_map(|t| tokenizer.token_to_id(t))
            .collect::<Vec<u32>>();
        let ids = vocab::encode(tokenizer, text)?;
        Ok(ids.iter().filter(|i| unk.contains(i)).count())
    }
    /// The 3D tokens this checkpoint was trained on.
    pub fn tokenizer_3d(&self) -> Result<Tokenizer3d> {
        Ok(self.tokens.clone())
    }
    /// Whether decoding keeps to the goal parser's reading (on by default, where the
    /// checkpoint has a parser; off: the decoder alone, as trained).
    pub fn set_keep_to_goal(&mut self, on: bool) {
        self.keep_to_goal = on;
        envs::sync::lock(&self.goal_cache).clear();
    }
    /// Guess "I saw" tokens with `draft` (None: one token a pass, as without a draft file).
    pub fn set_draft(&mut self, draft: Option<SawDraft>) {
        self.draft = draft;
    }
    /// Whether decoding keeps to the goal parser's reading: asked, and there is a parser.
    pub fn keeps_to_goal(&self) -> bool {
        self.keep_to_goal && self.goal_parser.is_some()
    }
    /// What the goal parser reads in `goal` (None: the model has no parser).
    pub fn parse_goal(&self, goal: &str) -> Result<Option<GoalParse>> {
        Ok(self.read_goal(goal)?.map(|r| r.parse))
    }
    /// [`SceneLlm::parse_goal`] with each head's confidence.
    pub fn read_goal(&self, goal: &str) -> Result<Option<ReadGoal>> {
        match &self.goal_encoder {
            Some(e) => Ok(self.goal_entry(e, goal)?.read),
            None => Ok(None),
        }
    }
    /// The classes a seen object may rest on, for a [`SceneTracker`].
    pub fn support_classes(&self) -> &Places {
        &self.support_classes
    }
    /// Whether `class` (as plans name it, any case) is a place a search may walk to.
    pub fn is_place(&self, class: &str) -> bool {
        self.places.contains(&class.to_lowercase())
    }

    /// The checkpoint's model card: its backbone, 3D-token recipe, "I saw" format, goal
    /// width and adapter.
    pub fn card(&self) -> &ModelCard {
        self.model.card()
    }
}
