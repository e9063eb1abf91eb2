//! The high-level planners the agent loop asks for "Next-step:": the Scene-LLM checkpoint
//! (with its egocentric "I saw" query) and the oracle that feeds the ground-truth plan.

use std::collections::{BTreeSet, HashMap};
use std::path::Path;

use anyhow::{Context, Result};
use candle_core::{IndexOp, Tensor};
use envs::alfred::{Constants, PlanStep};
use envs::Observation;
use planner::decode::StepMask;
use planner::decode::{valid_steps, StepGrammar};
use planner::goal_parse::{GoalParse, GoalParser, ReadGoal};
use planner::goal_steps::StepFilter;
use planner::model::{Cache, Ops};
use planner::prompt::{StepWords, NEXT_STEP, STEP_END};
use planner::supports::{Places, Supports};
use planner::text_encoder::TextEncoder;
use planner::tokens::{TokenRecipe, Tokenizer3d};
use planner::train::Trainer;
use planner::{vocab, SceneMemory, SemanticTable};

use crate::controller::FrameSink;

/// Every step the grammar allows: ALFRED's classes (and slices) as objects, receptacles by the
/// names plans use (`Sink`, `Bathtub` for the basins).
pub fn grammar_steps(constants: &Constants) -> Vec<String> {
    let (objects, receptacles) = step_classes(constants);
    valid_steps(&objects, &receptacles)
}

/// The class words the model speaks steps with, for every class a step may name.
pub fn step_words(constants: &Constants) -> StepWords {
    let (objects, receptacles) = step_classes(constants);
    StepWords::new(objects.iter().chain(&receptacles).map(String::as_str))
}

fn step_classes(constants: &Constants) -> (Vec<String>, Vec<String>) {
    let mut objects: Vec<String> = constants.objects.clone();
    objects.extend(
        [
            "AppleSliced",
            "BreadSliced",
            "LettuceSliced",
            "PotatoSliced",
            "TomatoSliced",
            "Faucet",
        ]
        .map(String::from),
    );
    let mut receptacles: Vec<String> = constants.receptacles.clone();
    receptacles.extend(["Sink", "Bathtub"].map(String::from));
    (objects, receptacles)
}

/// The classes a seen object may rest on ([`planner::supports`]).
pub fn places(constants: &Constants) -> Places {
    Places::new(
        &constants.receptacles,
        &constants.movable_receptacles,
        &constants.openable_class_list,
    )
}

/// Where to go for a pickup of `object`: `target` when the frames have shown such an object
/// resting there (or none resting anywhere), else the place most of them were seen on
/// (lower-case, as plans name it), other than the goal's destination (`goal_place`: another
/// instance already there is not the one to move). The language can only guess where things
/// are; the frames show it. A Navigation to the object itself (one on the floor) is kept.
pub fn place_for_pickup(
    target: &str,
    object: &str,
    goal_place: Option<&str>,
    supports: &Supports,
) -> Option<String> {
    if target.eq_ignore_ascii_case(object) {
        return None;
    }
    let on = supports.of_class(object);
    if on.iter().any(|(s, _)| s.eq_ignore_ascii_case(target)) {
        return None;
    }
    on.iter()
        .find(|(s, _)| !goal_place.is_some_and(|g| s.eq_ignore_ascii_case(g)))
        .map(|(s, _)| s.to_lowercase())
}

/// [`place_for_pickup`] on every `Navigation` of a plan that a pickup follows.
pub fn ground_pickups(plan: &mut [String], goal_place: Option<&str>, supports: &Supports) {
    for i in 1..plan.len() {
        let (Some(nav), Some(pick)) = (parse_step(&plan[i - 1]), parse_step(&plan[i])) else {
            continue;
        };
        if nav.action == "Navigation" && pick.action == "PickupObject" {
            if let Some(place) = place_for_pickup(&nav.object, &pick.object, goal_place, supports) {
                plan[i - 1] = format!("Navigation {place}");
            }
        }
    }
}

/// `"PutObject mug sink"` → the step (names kept lower-case; the controller matches any case).
pub fn parse_step(text: &str) -> Option<PlanStep> {
    let mut words = text.split_whitespace();
    let action = words.next()?.to_string();
    let object = words.next()?.to_string();
    let receptacle = words.next().map(str::to_string);
    Some(PlanStep {
        action,
        object,
        receptacle,
    })
}

/// The 3D tokenizer over the bundled semantic table.
pub fn tokenizer_3d(recipe: TokenRecipe) -> Result<Tokenizer3d> {
    let path = envs::bundled::SEMANTIC.require()?;
    let table =
        SemanticTable::load(&path).with_context(|| format!("loading {}", path.display()))?;
    Ok(Tokenizer3d::new(table, recipe)?)
}

/// The scene memory on the token grid, updated with every frame the body sees.
pub struct SceneTracker {
    pub tokens: Tokenizer3d,
    pub memory: SceneMemory,
    /// Every object class some frame has shown.
    pub seen: BTreeSet<String>,
    /// What the frames have shown each object resting on.
    pub supports: Supports,
    places: Places,
}

impl SceneTracker {
    pub fn new(tokens: Tokenizer3d, places: Places) -> Result<SceneTracker> {
        let memory = tokens.memory()?;
        Ok(SceneTracker {
            tokens,
            memory,
            seen: BTreeSet::new(),
            supports: Supports::default(),
            places,
        })
    }

    pub fn scene_features(&self) -> Vec<f32> {
        self.tokens.scene_features(&self.memory)
    }
}

impl FrameSink for SceneTracker {
    fn frame(&mut self, obs: &Observation) -> Result<()> {
        let v = self.tokens.frame_voxels(obs)?;
        self.memory.update(&v)?;
        self.seen.extend(obs.visible_classes());
        self.supports.frame(obs, &self.places);
        Ok(())
    }
}

impl FrameSink for Option<SceneTracker> {
    fn frame(&mut self, obs: &Observation) -> Result<()> {
        match self {
            Some(t) => t.frame(obs),
            None => Ok(()),
        }
    }
}

/// A trained checkpoint with its step grammar.
pub struct ModelPlanner {
    pub trainer: Trainer,
    /// The frozen goal encoder, for a checkpoint that reads the goal as goal tokens.
    goal_encoder: Option<TextEncoder>,
    /// The goal parser whose sentence its planning prompts hold, when it was trained so.
    goal_parser: Option<GoalParser>,
    /// Goal tokens (and the parser's reading) of the goals seen lately: an episode asks with
    /// one goal at every step.
    goal_cache: std::sync::Mutex<HashMap<String, GoalEntry>>,
    /// Decode only steps that keep to the goal parser's reading (`planner::goal_steps`).
    keep_to_goal: bool,
    /// The masks of the filters met lately (a filter widened by the scene is met again at
    /// every later step of its episode).
    masks: std::sync::Mutex<HashMap<StepFilter, std::sync::Arc<StepMask>>>,
    grammar: StepGrammar,
    words: StepWords,
    /// The receptacle and lamp classes as steps name them (lower-case): the places another
    /// Navigation may look for an object ([`ModelPlanner::next_navigation`]). Not the movable
    /// receptacles: ALFRED's plans walk to a pot or a mug only for that pot or mug itself,
    /// never to find something else in it (a potato looked for in a mug, a pot taken for the
    /// pan that is in the fridge).
    places: BTreeSet<String>,
    /// The token that closes a step ([`STEP_END`]).
    step_end: u32,
    /// The classes a seen object may rest on.
    support_classes: Places,
    /// The 3D tokenizer (its semantic table read once, at load: a missing table is a setup
    /// error, not every episode's).
    tokens: Tokenizer3d,
}

/// What one goal gives every query of its episode.
#[derive(Clone)]
struct GoalEntry {
    states: Vec<f32>,
    read: Option<ReadGoal>,
    /// The reading's filter and the steps it allows, when the planner keeps to it.
    kept: Option<(StepFilter, std::sync::Arc<StepMask>)>,
}

/// Longest "I saw" answer, in tokens: plain texts are about half as long as grounded ones.
/// A description cut at the token cap, back to its last whole item (items are joined by "; ").
fn whole_items(text: &str) -> &str {
    text.rfind("; ").map_or(text, |at| text[..at].trim_end())
}

fn max_description_tokens(saw: planner::saw::SawFormat) -> usize {
    match saw {
        planner::saw::SawFormat::Plain => 64,
        planner::saw::SawFormat::Grounded => 128,
    }
}
/// The weights decoding reads (`SCENE_LLM_DECODE`: f32, q8_0, q4_0 or q4_1): by default q8_0
/// for a pretrained backbone (BENCHMARKS.md, "Inference speed"), f32 for `tiny`, whose
/// figures are measured exact.
pub fn decode_weights(pretrained: bool) -> Result<Option<candle_core::quantized::GgmlDType>> {
    use candle_core::quantized::GgmlDType;
    let asked = std::env::var("SCENE_LLM_DECODE").ok();
    Ok(match asked.as_deref() {
        None | Some("") => pretrained.then_some(GgmlDType::Q8_0),
        Some("f32") => None,
        Some("q8_0") => Some(GgmlDType::Q8_0),
        Some("q4_0") => Some(GgmlDType::Q4_0),
        Some("q4_1") => Some(GgmlDType::Q4_1),
        Some(other) => anyhow::bail!("SCENE_LLM_DECODE is {other:?}; use f32, q8_0, q4_0 or q4_1"),
    })
}

/// The place a `Navigation` step walks to; a sink is its basin, a bathtub its basin (one
/// place, tried once).
fn place(step: &str) -> Option<&str> {
    step.strip_prefix("Navigation ").map(|p| match p {
        "sink" => "sinkbasin",
        "bathtub" => "bathtubbasin",
        other => other,
    })
}

/// Goals whose tokens are kept at once.
const GOAL_CACHE: usize = 64;
/// Longest plan a static query builds.
const MAX_PLAN_STEPS: usize = 40;

impl ModelPlanner {
    pub fn load(dir: &Path, constants: &Constants) -> Result<ModelPlanner> {
        // LoRA folded into the base: inference runs one matmul per projection.
        let mut trainer = Trainer::load_weights(dir)
            .and_then(Trainer::merged)
            .with_context(|| format!("loading {}", dir.display()))?;
        let decoding = decode_weights(trainer.state().backbone.is_pretrained())?;
        trainer
            .llama
            .quantize_decoding(decoding)
            .with_context(|| format!("quantising {} for decoding", dir.display()))?;
        let words = step_words(constants);
        let step_end = trainer.tokenizer().token_to_id(STEP_END).with_context(|| {
            format!(
                "{}: the tokenizer has no {STEP_END:?} token to close a step",
                dir.join("tokenizer.json").display()
            )
        })?;
        let grammar = StepGrammar::new(grammar_steps(constants), step_end, |s| {
            vocab::encode(trainer.tokenizer(), &words.speak(s))
        })
        .with_context(|| format!("the step grammar of {}", dir.display()))?;
        let goal_encoder = if trainer.state().goal_dim > 0 {
            let own = dir.join("encoder");
            let at = if own.exists() {
                own
            } else {
                envs::bundled::ENCODER.require()?
            };
            let encoder = TextEncoder::load(&at)
                .with_context(|| format!("loading the goal encoder {}", at.display()))?;
            anyhow::ensure!(
                encoder.dim() == trainer.state().goal_dim,
                "{}: goal tokens of width {}, but the encoder {} gives {}",
                dir.join("state.json").display(),
                trainer.state().goal_dim,
                at.display(),
                encoder.dim()
            );
            Some(encoder)
        } else {
            None
        };
        let goal_parser = if trainer.state().goal_parse {
            anyhow::ensure!(
                goal_encoder.is_some(),
                "{}: goal_parse is set but the model reads no goal tokens",
                dir.join("state.json").display()
            );
            Some(
                GoalParser::load(dir)
                    .with_context(|| format!("loading the goal parser of {}", dir.display()))?,
            )
        } else {
            None
        };
        let tokens = tokenizer_3d(trainer.state().tokens)?;
        Ok(ModelPlanner {
            tokens,
            trainer,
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

    /// How many of `text`'s words the checkpoint's tokenizer cannot spell (its unknown token):
    /// the goal encoder's WordPiece when the goal is read as goal tokens.
    pub fn unknown_words(&self, text: &str) -> Result<usize> {
        if let Some(e) = &self.goal_encoder {
            return Ok(e.unknown_words(text)?);
        }
        let tokenizer = self.trainer.tokenizer();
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

    /// `[3D] features [/3D]` (if any) followed by the prompt's embeddings, as (T, H).
    fn prefix(&self, features: &[f32], prompt: &str) -> planner::Result<Tensor> {
        let device = self.trainer.device();
        let dim = self.trainer.state().feature_dim;
        let mut parts = Vec::new();
        if !features.is_empty() {
            let f = Tensor::from_slice(features, (features.len() / dim, dim), device)?;
            parts.push(self.trainer.projector.scene_block(&f)?);
        }
        parts.push(self.embed(&vocab::encode(self.trainer.tokenizer(), prompt)?)?);
        Ok(Tensor::cat(&parts, 0)?)
    }

    /// The planning query: the goal's words, or `[goal] goal tokens [/goal]` before the rest.
    fn planning_prefix(
        &self,
        scene: &[f32],
        description: &str,
        goal: &str,
        spoken: &[String],
    ) -> Result<Tensor> {
        let prompt = planner::prompt::planning_query(description, goal, spoken).after;
        let Some(encoder) = &self.goal_encoder else {
            return Ok(self.prefix(scene, &prompt)?);
        };
        let GoalEntry { states, read, .. } = self.goal_entry(encoder, goal)?;
        let mut rest = planner::prompt::without_task(&prompt, goal);
        if let Some(r) = &read {
            rest = planner::prompt::with_goal_line(&rest, &r.parse.sentence());
        }
        let rest = self.prefix(scene, &rest)?;
        Ok(Tensor::cat(
            &[&self.trainer.goal_block(&states)?, &rest],
            0,
        )?)
    }

    /// Whether decoding keeps to the goal parser's reading (on by default, where the
    /// checkpoint has a parser; off: the decoder alone, as trained).
    pub fn set_keep_to_goal(&mut self, on: bool) {
        self.keep_to_goal = on;
        self.goal_cache
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clear();
    }

    /// Whether decoding keeps to the goal parser's reading: asked, and there is a parser.
    pub fn keeps_to_goal(&self) -> bool {
        self.keep_to_goal && self.goal_parser.is_some()
    }

    /// The goal's token states, its reading (when the model reads one) and the steps it
    /// allows, cached.
    fn goal_entry(&self, encoder: &TextEncoder, goal: &str) -> Result<GoalEntry> {
        let cached = self
            .goal_cache
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .get(goal)
            .cloned();
        if let Some(c) = cached {
            return Ok(c);
        }
        let states = encoder.token_states(goal)?;
        let read = match &self.goal_parser {
            Some(p) => Some(p.read(&states)?),
            None => None,
        };
        let kept = match &read {
            Some(r) if self.keep_to_goal => {
                let filter = StepFilter::new(r, planner::goal_steps::MIN_CONFIDENCE);
                let mask = std::sync::Arc::new(self.grammar.mask(|step| filter.allows(step)));
                Some((filter, mask))
            }
            _ => None,
        };
        let entry = GoalEntry { states, read, kept };
        let mut cache = self
            .goal_cache
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        // A few workers' episodes at a time; a long run does not grow it.
        if cache.len() >= GOAL_CACHE {
            cache.clear();
        }
        cache.insert(goal.to_string(), entry.clone());
        Ok(entry)
    }

    /// The steps decoding may choose for `goal` when the scene has shown `seen` (None: any
    /// the grammar allows).
    fn goal_mask(
        &self,
        goal: &str,
        seen: &BTreeSet<String>,
    ) -> Result<Option<std::sync::Arc<StepMask>>> {
        let entry = match &self.goal_encoder {
            Some(e) if self.keeps_to_goal() => self.goal_entry(e, goal)?,
            _ => return Ok(None),
        };
        let (Some(read), Some((base, base_mask))) = (&entry.read, entry.kept) else {
            return Ok(None);
        };
        let filter = StepFilter::in_scene(read, planner::goal_steps::MIN_CONFIDENCE, seen);
        if filter == base {
            return Ok(Some(base_mask));
        }
        let mut masks = self
            .masks
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(m) = masks.get(&filter) {
            return Ok(Some(m.clone()));
        }
        if masks.len() >= GOAL_CACHE {
            masks.clear();
        }
        let mask = std::sync::Arc::new(self.grammar.mask(|step| filter.allows(step)));
        masks.insert(filter, mask.clone());
        Ok(Some(mask))
    }

    /// What the goal parser reads in `goal` (None: the model has no parser).
    pub fn parse_goal(&self, goal: &str) -> Result<Option<GoalParse>> {
        Ok(self.read_goal(goal)?.map(|r| r.parse))
    }

    /// [`ModelPlanner::parse_goal`] with each head's confidence.
    pub fn read_goal(&self, goal: &str) -> Result<Option<ReadGoal>> {
        match &self.goal_encoder {
            Some(e) => Ok(self.goal_entry(e, goal)?.read),
            None => Ok(None),
        }
    }

    fn embed(&self, ids: &[u32]) -> planner::Result<Tensor> {
        let t = Tensor::new(ids, self.trainer.device())?.unsqueeze(0)?;
        Ok(self.trainer.llama.embed_ids(&t)?.squeeze(0)?)
    }

    /// Logits after `x` (T, H) at `pos`, through the cache: the head on the last row only
    /// (on every row of a 500-token prefill it would cost SmolLM2 a tenth of the pass).
    fn next_logits(&self, x: &Tensor, pos: usize, cache: &mut Cache) -> planner::Result<Vec<f32>> {
        let n = x.dims()[0];
        let llama = &self.trainer.llama;
        let hidden = llama.forward_hidden(&x.unsqueeze(0)?, pos, Some(cache), Ops::Fused)?;
        let last = hidden.i((0, n - 1))?.unsqueeze(0)?;
        Ok(llama.logits(&last)?.squeeze(0)?.to_vec1::<f32>()?)
    }

    /// The egocentric query: frame tokens, " I saw" → greedy text until the end token.
    pub fn describe(&self, frame_features: &[f32]) -> Result<String> {
        let prefix = self.prefix(frame_features, &planner::prompt::frame_query().after)?;
        let mut cache = Cache::default();
        let mut logits = self.next_logits(&prefix, 0, &mut cache)?;
        let mut out = Vec::new();
        let cap = max_description_tokens(self.trainer.state().saw);
        let mut ended = false;
        for pos in prefix.dims()[0]..prefix.dims()[0] + cap {
            let best = logits
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map_or(self.trainer.eos(), |(i, _)| i as u32);
            if best == self.trainer.eos() {
                ended = true;
                break;
            }
            out.push(best);
            logits = self.next_logits(&self.embed(&[best])?, pos, &mut cache)?;
        }
        let text = self
            .trainer
            .tokenizer()
            .decode(&out, true)
            .map_err(|e| anyhow::anyhow!("decoding the description: {e}"))?;
        Ok(if ended {
            text
        } else {
            whole_items(&text).to_string()
        })
    }

    /// One "Next-step:" answer under the step grammar.
    pub fn next_step(
        &self,
        scene: &[f32],
        description: &str,
        goal: &str,
        done: &[String],
    ) -> Result<String> {
        self.next_step_seeing(scene, &BTreeSet::new(), description, goal, done)
    }

    /// [`ModelPlanner::next_step`] where the frames so far have shown the classes `seen`
    /// (the goal constraint lets the scene widen a parse: `StepFilter::in_scene`).
    pub fn next_step_seeing(
        &self,
        scene: &[f32],
        seen: &BTreeSet<String>,
        description: &str,
        goal: &str,
        done: &[String],
    ) -> Result<String> {
        let mask = self.goal_mask(goal, seen)?;
        self.answer(scene, description, goal, done, mask.as_deref())
    }

    /// The planning query's greedy answer under the grammar, within `mask` if given.
    fn answer(
        &self,
        scene: &[f32],
        description: &str,
        goal: &str,
        done: &[String],
        mask: Option<&StepMask>,
    ) -> Result<String> {
        Ok(self
            .answer_and_next(scene, description, goal, done, mask, &|_| false)?
            .0)
    }

    /// [`ModelPlanner::answer`], and where `peek` holds for the answer, the step the model
    /// would plan after it, on the same cache (as a static plan goes on).
    fn answer_and_next(
        &self,
        scene: &[f32],
        description: &str,
        goal: &str,
        done: &[String],
        mask: Option<&StepMask>,
        peek: &dyn Fn(&str) -> bool,
    ) -> Result<(String, Option<String>)> {
        let spoken: Vec<String> = done.iter().map(|s| self.words.speak(s)).collect();
        let prefix = self.planning_prefix(scene, description, goal, &spoken)?;
        let mut cache = Cache::default();
        let logits = self.next_logits(&prefix, 0, &mut cache)?;
        let (step, tokens) = self.decode_step(logits, prefix.dims()[0], &mut cache, mask)?;
        if !peek(&step) {
            return Ok((step, None));
        }
        let between = self.between_steps()?;
        let pos = prefix.dims()[0] + tokens;
        let logits = self.next_logits(&self.embed(&between)?, pos, &mut cache)?;
        let (next, _) = self.decode_step(logits, pos + between.len(), &mut cache, mask)?;
        Ok((step, Some(next)))
    }

    /// [`ModelPlanner::next_step_seeing`] where the frames have shown what objects rest on
    /// (`supports`): a Navigation the model would follow with a pickup goes where such an
    /// object was seen ([`place_for_pickup`]).
    pub fn next_step_grounded(
        &self,
        scene: &[f32],
        seen: &BTreeSet<String>,
        supports: &Supports,
        description: &str,
        goal: &str,
        done: &[String],
    ) -> Result<String> {
        let mask = self.goal_mask(goal, seen)?;
        let goal_place = self.parse_goal(goal)?.map(|p| p.destination);
        // Only a Navigation that some pickup the goal allows would send elsewhere is worth
        // decoding the next step for.
        let peek = |step: &str| {
            parse_step(step).is_some_and(|nav| {
                nav.action == "Navigation"
                    && self.grammar.kept(mask.as_deref()).any(|s| {
                        s.strip_prefix("PickupObject ").is_some_and(|object| {
                            place_for_pickup(&nav.object, object, goal_place.as_deref(), supports)
                                .is_some()
                        })
                    })
            })
        };
        let (step, next) =
            self.answer_and_next(scene, description, goal, done, mask.as_deref(), &peek)?;
        let Some(next) = next else {
            return Ok(step);
        };
        // The same rule a static plan applies, on the answer and the step after it.
        let mut two = [step, next];
        ground_pickups(&mut two, goal_place.as_deref(), supports);
        let [step, _] = two;
        Ok(step)
    }

    /// The classes a seen object may rest on, for a [`SceneTracker`].
    pub fn support_classes(&self) -> &Places {
        &self.support_classes
    }

    /// Where else to go: the model's likeliest `Navigation` after `done` to a receptacle or lamp
    /// the frames have shown (`seen`), other than those in `tried`, within the goal's reading
    /// (which walks to a lamp only to turn it on). The loop asks it when a step's object never
    /// came into view where the plan led: the decoder's next choices of place for the object
    /// are where an expert would look next. `None` when no such place is left.
    #[allow(clippy::too_many_arguments)]
    pub fn next_navigation(
        &self,
        scene: &[f32],
        seen: &BTreeSet<String>,
        description: &str,
        goal: &str,
        done: &[String],
        tried: &[String],
        inside_first: bool,
    ) -> Result<Option<String>> {
        let filter = match &self.goal_encoder {
            Some(e) if self.keeps_to_goal() => self
                .goal_entry(e, goal)?
                .read
                .map(|r| StepFilter::in_scene(&r, planner::goal_steps::MIN_CONFIDENCE, seen)),
            _ => None,
        };
        let tried: Vec<&str> = tried.iter().filter_map(|t| place(t)).collect();
        // Only where the frames have shown such a place: a kitchen has no ottoman to walk to.
        let shown: BTreeSet<String> = seen
            .iter()
            .filter_map(|c| place(&format!("Navigation {}", c.to_lowercase())).map(String::from))
            .collect();
        let allowed = |step: &str| {
            place(step).is_some_and(|p| {
                self.places.contains(p) && shown.contains(p) && !tried.contains(&p)
            }) && filter.as_ref().is_none_or(|f| f.allows(step))
        };
        if !self.grammar.steps().iter().any(|s| allowed(s)) {
            return Ok(None);
        }
        // A thing never seen anywhere is likelier inside something closed than on a surface
        // the frames have swept.
        let inside = |step: &str| {
            allowed(step)
                && place(step).is_some_and(|p| {
                    self.support_classes
                        .closed
                        .iter()
                        .any(|c| c.eq_ignore_ascii_case(p))
                })
        };
        let mask = if inside_first && self.grammar.steps().iter().any(|s| inside(s)) {
            self.grammar.mask(inside)
        } else {
            self.grammar.mask(allowed)
        };
        Ok(Some(self.answer(
            scene,
            description,
            goal,
            done,
            Some(&mask),
        )?))
    }

    /// Whether `class` (as plans name it, any case) is a place a search may walk to.
    pub fn is_place(&self, class: &str) -> bool {
        self.places.contains(&class.to_lowercase())
    }

    /// The model's choice among `options` (steps as plans write them); the last option where
    /// the grammar holds none of them.
    pub fn choose_among(
        &self,
        scene: &[f32],
        description: &str,
        goal: &str,
        done: &[String],
        options: &[String],
    ) -> Result<String> {
        let allowed = |step: &str| options.iter().any(|o| o.eq_ignore_ascii_case(step));
        if !self.grammar.steps().iter().any(|s| allowed(s)) {
            return options.last().cloned().context("choose_among: no options");
        }
        let mask = self.grammar.mask(allowed);
        self.answer(scene, description, goal, done, Some(&mask))
    }

    /// The grammar's greedy step from `logits` (those after position `pos - 1`), feeding its
    /// tokens through the cache; returns the step and its token count.
    fn decode_step(
        &self,
        logits: Vec<f32>,
        pos: usize,
        cache: &mut Cache,
        mask: Option<&StepMask>,
    ) -> Result<(String, usize)> {
        let mut first = Some(logits);
        let (step, tokens) =
            self.grammar
                .decode(mask, |so_far| match (so_far.last(), first.take()) {
                    (None, Some(l)) => Ok(l),
                    (Some(&t), _) => {
                        self.next_logits(&self.embed(&[t])?, pos + so_far.len() - 1, cache)
                    }
                    (None, None) => unreachable_logits(),
                })?;
        Ok((step, tokens.len()))
    }

    /// A whole static plan: next steps until `Stop`, each answer fed back as a completed step
    /// (greedy: [`ModelPlanner::static_plan_beam`] with one beam).
    pub fn static_plan(&self, scene: &[f32], description: &str, goal: &str) -> Result<Vec<String>> {
        self.static_plan_beam(scene, description, goal, 1)
    }

    /// The most probable whole plan `width` beams find, searched token by token under the step
    /// grammar. The query for each step extends the previous one by its answer, so each beam
    /// keeps one KV cache for its whole plan (the same logits as asking
    /// [`ModelPlanner::next_step`] each time); the `. Next-step:` between steps is given, not
    /// scored. With one beam this is greedy decoding.
    pub fn static_plan_beam(
        &self,
        scene: &[f32],
        description: &str,
        goal: &str,
        width: usize,
    ) -> Result<Vec<String>> {
        Ok(self.static_plan_scored(scene, description, goal, width)?.0)
    }

    /// [`ModelPlanner::static_plan_beam`] with the plan's log-probability.
    pub fn static_plan_scored(
        &self,
        scene: &[f32],
        description: &str,
        goal: &str,
        width: usize,
    ) -> Result<(Vec<String>, f64)> {
        self.static_plan_seeing(scene, &BTreeSet::new(), description, goal, width)
    }

    /// [`ModelPlanner::static_plan_scored`] where the start look-around showed `seen`.
    pub fn static_plan_seeing(
        &self,
        scene: &[f32],
        seen: &BTreeSet<String>,
        description: &str,
        goal: &str,
        width: usize,
    ) -> Result<(Vec<String>, f64)> {
        let (cache, pos, log_probs, between) = self.plan_start(scene, description, goal)?;
        let mask = self.goal_mask(goal, seen)?;
        let mut beams = vec![Beam {
            cache,
            pos,
            log_probs,
            node: 0,
            done: Vec::new(),
            score: 0.0,
            finished: false,
        }];
        while beams.iter().any(|b| !b.finished) {
            // Every one-token extension of every live beam; finished beams compete as they are.
            let mut options: Vec<(f64, usize, Option<Extension>)> = Vec::new();
            for (i, b) in beams.iter().enumerate() {
                if b.finished {
                    options.push((b.score, i, None));
                    continue;
                }
                for (t, next) in self.grammar.next_tokens(b.node, mask.as_deref()) {
                    let lp = b
                        .log_probs
                        .get(t as usize)
                        .copied()
                        .unwrap_or(f32::NEG_INFINITY);
                    options.push((b.score + f64::from(lp), i, Some((t, next))));
                }
            }
            options.sort_by(|a, b| {
                b.0.total_cmp(&a.0)
                    .then(a.1.cmp(&b.1))
                    .then(a.2.map(|o| o.0).cmp(&b.2.map(|o| o.0)))
            });
            options.truncate(width.max(1));
            let mut next_beams = Vec::with_capacity(options.len());
            for (score, i, extension) in options {
                let parent = &beams[i];
                let Some((token, node)) = extension else {
                    next_beams.push(parent.clone());
                    continue;
                };
                let mut b = parent.clone();
                b.score = score;
                match node {
                    Some(node) => {
                        let x = self.embed(&[token])?;
                        b.log_probs = log_softmax(&self.next_logits(&x, b.pos, &mut b.cache)?);
                        b.pos += 1;
                        b.node = node;
                    }
                    None => {
                        let step = self.grammar.step_at(b.node).unwrap_or("Stop").to_string();
                        b.node = 0;
                        if step == "Stop" {
                            b.finished = true;
                        } else {
                            b.done.push(step);
                            if b.done.len() >= MAX_PLAN_STEPS {
                                b.finished = true;
                            } else {
                                let x = self.embed(&between)?;
                                b.log_probs =
                                    log_softmax(&self.next_logits(&x, b.pos, &mut b.cache)?);
                                b.pos += between.len();
                            }
                        }
                    }
                }
                next_beams.push(b);
            }
            beams = next_beams;
        }
        Ok(beams
            .into_iter()
            .next()
            .map(|b| (b.done, b.score))
            .unwrap_or_default())
    }

    /// A static plan's start: the cache after the planning query, its length, the first
    /// step's token log-probabilities, and the tokens given between steps (`. Next-step:`).
    fn plan_start(
        &self,
        scene: &[f32],
        description: &str,
        goal: &str,
    ) -> Result<(Cache, usize, Vec<f32>, Vec<u32>)> {
        let prefix = self.planning_prefix(scene, description, goal, &[])?;
        let mut cache = Cache::default();
        let log_probs = log_softmax(&self.next_logits(&prefix, 0, &mut cache)?);
        Ok((cache, prefix.dims()[0], log_probs, self.between_steps()?))
    }

    /// The tokens given between a completed step and the next: its closing token, then
    /// `. Next-step:`.
    fn between_steps(&self) -> Result<Vec<u32>> {
        Ok(std::iter::once(self.step_end)
            .chain(vocab::encode(self.trainer.tokenizer(), NEXT_STEP)?)
            .collect())
    }

    /// The log-probability the model gives `plan` followed by `Stop` (the sum over every step's
    /// tokens and closing token; the `. Next-step:` between steps is given), by teacher forcing.
    pub fn plan_log_prob(
        &self,
        scene: &[f32],
        description: &str,
        goal: &str,
        plan: &[String],
    ) -> Result<f64> {
        let (mut cache, mut pos, mut log_probs, between) =
            self.plan_start(scene, description, goal)?;
        let lp = |log_probs: &[f32], t: u32| {
            f64::from(
                log_probs
                    .get(t as usize)
                    .copied()
                    .unwrap_or(f32::NEG_INFINITY),
            )
        };
        let mut total = 0.0;
        let stop = "Stop".to_string();
        for (i, step) in plan.iter().chain([&stop]).enumerate() {
            for t in vocab::encode(self.trainer.tokenizer(), &self.words.speak(step))? {
                total += lp(&log_probs, t);
                log_probs = log_softmax(&self.next_logits(&self.embed(&[t])?, pos, &mut cache)?);
                pos += 1;
            }
            total += lp(&log_probs, self.step_end);
            if i < plan.len() {
                log_probs =
                    log_softmax(&self.next_logits(&self.embed(&between)?, pos, &mut cache)?);
                pos += between.len();
            }
        }
        Ok(total)
    }
}

/// A token that extends a beam, and the trie node it leads to (`None`: it closes the step).
type Extension = (u32, Option<usize>);

/// One partial plan of the beam search.
#[derive(Clone)]
struct Beam {
    cache: Cache,
    /// Positions fed so far.
    pos: usize,
    /// Log-probabilities of the next token.
    log_probs: Vec<f32>,
    /// Trie node of the step being spelled.
    node: usize,
    done: Vec<String>,
    /// Sum of the chosen tokens' log-probabilities.
    score: f64,
    finished: bool,
}

fn log_softmax(logits: &[f32]) -> Vec<f32> {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let sum: f32 = logits.iter().map(|&l| (l - max).exp()).sum();
    let log_z = max + sum.ln();
    logits.iter().map(|&l| l - log_z).collect()
}

/// The grammar asks for the first logits once only; a second ask is a bug, reported as data.
fn unreachable_logits() -> planner::Result<Vec<f32>> {
    Err(planner::PlannerError::Table {
        path: "<step grammar>".into(),
        message: "asked twice for a step's first logits".into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A description cut by the token cap loses its unfinished item, not a whole one.
    #[test]
    fn a_capped_description_ends_on_a_whole_item() {
        assert_eq!(
            whole_items("a mug on the table ahead, near; a fridge on the le"),
            "a mug on the table ahead, near"
        );
        assert_eq!(whole_items("a mug ahead"), "a mug ahead");
    }

    fn bundled() -> (ModelPlanner, Constants) {
        let statics = crate::data::StaticData::load(&envs::alfred::default_data_dir()).unwrap();
        let constants = statics.constants.as_ref().clone();
        let planner = ModelPlanner::load(&crate::data::default_checkpoint(), &constants).unwrap();
        (planner, constants)
    }

    #[test]
    fn a_beam_search_scores_its_plan_as_teacher_forcing_does() {
        let (m, _) = bundled();
        let description = "a counter top ahead, near; a fridge on the left, far";
        for goal in [
            "Put a washed apple in the fridge.",
            "Put two pencils on the desk.",
            "Slice a tomato and put a slice in the microwave.",
        ] {
            for width in [1, 4] {
                let (plan, score) = m.static_plan_scored(&[], description, goal, width).unwrap();
                let forced = m.plan_log_prob(&[], description, goal, &plan).unwrap();
                assert!(forced.is_finite() && forced < 0.0, "{forced}");
                assert!(
                    (score - forced).abs() < 1e-3,
                    "{goal}, {width}: {score} vs {forced}"
                );
            }
        }
    }

    #[test]
    fn a_static_plan_on_one_cache_equals_asking_step_by_step() {
        let (m, _) = bundled();
        let dim = m.trainer.state().feature_dim;
        // Scene tokens of no particular scene (pseudo-random), and none (text-only).
        let mut seed = 11u64;
        let scene: Vec<f32> = (0..24 * dim)
            .map(|_| {
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
                ((seed >> 40) as f32 / (1u64 << 24) as f32) - 0.5
            })
            .collect();
        for (features, goal) in [
            (&scene[..], "Put a washed apple in the fridge."),
            (&[][..], "Examine a CD by the light of a lamp."),
        ] {
            let description = "a fridge ahead, far; a counter top on the left, near";
            let plan = m.static_plan(features, description, goal).unwrap();
            let mut asked: Vec<String> = Vec::new();
            while asked.len() < MAX_PLAN_STEPS {
                let step = m.next_step(features, description, goal, &asked).unwrap();
                if step == "Stop" {
                    break;
                }
                asked.push(step);
            }
            assert_eq!(plan, asked, "{goal}");
            assert!(!plan.is_empty(), "{goal}");
        }
    }

    /// A Navigation before a pickup goes where the frames showed the object (through the
    /// bowl it sits in), unless the model's place holds one, it walks to the object itself, or
    /// the only one seen is at the goal's destination.
    #[test]
    fn a_pickup_goes_where_the_frames_showed_the_object() {
        use envs::geometry::{Camera, Pose};
        use envs::{Instance, ObjectId, Observation};
        let (_, constants) = bundled();
        let places = places(&constants);
        let column = |classes: &[&str], ids: &[u32]| Observation {
            pose: Pose {
                cell: (0, 0),
                y_m: 0.9,
                heading: 0,
                horizon_deg: 30,
            },
            camera: Camera::new(nalgebra::Point3::new(0.0, 1.5, 0.0), 0.0, 30.0),
            frame: envs::render::Frame {
                width: 1,
                height: ids.len(),
                rgb: vec![0; 3 * ids.len()],
                depth_m: vec![1.0; ids.len()],
                instance: ids.to_vec(),
            },
            instances: classes
                .iter()
                .enumerate()
                .map(|(i, c)| Instance {
                    object: (i > 0).then(|| ObjectId(format!("{c}|{i}"))),
                    class: c.to_string(),
                })
                .collect(),
        };
        let mut supports = Supports::default();
        supports.frame(
            &column(&["Floor", "Apple", "Bowl", "DiningTable"], &[1, 2, 3]),
            &places,
        );
        supports.frame(
            &column(&["Floor", "Mug", "CoffeeMachine"], &[1, 2]),
            &places,
        );
        let go = |target: &str, object: &str, goal: Option<&str>| {
            place_for_pickup(target, object, goal, &supports)
        };
        assert_eq!(go("countertop", "apple", None), Some("diningtable".into()));
        assert_eq!(go("diningtable", "apple", None), None);
        assert_eq!(go("apple", "apple", None), None);
        assert_eq!(go("countertop", "tomato", None), None, "no tomato was seen");
        assert_eq!(go("countertop", "mug", Some("CoffeeMachine")), None);
        assert_eq!(go("countertop", "mug", None), Some("coffeemachine".into()));
        let mut plan: Vec<String> = [
            "Navigation countertop",
            "PickupObject apple",
            "Navigation countertop",
            "PutObject apple countertop",
        ]
        .map(String::from)
        .to_vec();
        ground_pickups(&mut plan, None, &supports);
        assert_eq!(plan[0], "Navigation diningtable");
        assert_eq!(
            plan[2], "Navigation countertop",
            "a put's place is the goal's"
        );
    }

    /// Kept to the goal, every step of a plan passes the parse's filter, in static plans, beams
    /// and the loop's single steps; free, the decoder leaves it on these goals (the parser
    /// reads a floor lamp where the decoder walks to a desk lamp), and turning the constraint
    /// off gives the free plans back.
    #[test]
    fn another_place_is_a_shown_receptacle_not_yet_tried() {
        let (m, _) = bundled();
        let goal = "Put a clean rag in the tub.";
        let description = "a sink ahead, near";
        // A pot and a mug were seen too: a plan walks to one only for it, never to look in it.
        let seen: BTreeSet<String> = [
            "SinkBasin",
            "Sink",
            "CounterTop",
            "Cabinet",
            "Cloth",
            "Pot",
            "Mug",
        ]
        .map(String::from)
        .into();
        let ask = |tried: &[&str]| {
            let tried: Vec<String> = tried.iter().map(|t| t.to_string()).collect();
            m.next_navigation(&[], &seen, description, goal, &[], &tried, false)
                .unwrap()
        };
        // Tried at the basin: the sink is that same place, and the cloth, pot and mug are no
        // places.
        let first = ask(&["Navigation sinkbasin"]).unwrap();
        assert!(
            ["Navigation countertop", "Navigation cabinet"].contains(&first.as_str()),
            "{first}"
        );
        let second = ask(&["Navigation sink", first.as_str()]).unwrap();
        assert!(
            ["Navigation countertop", "Navigation cabinet"].contains(&second.as_str()),
            "{second}"
        );
        assert_ne!(first, second);
        // Every shown place tried: none is left, not one the frames never showed.
        assert_eq!(ask(&["Navigation sink", &first, &second]), None);
        // For a thing no frame has shown, the shown places that open come first: the cabinet,
        // where the model alone walks to the counter.
        let hidden = m
            .next_navigation(&[], &seen, description, goal, &[], &[], true)
            .unwrap();
        assert_eq!(hidden.as_deref(), Some("Navigation cabinet"));
        let free = m
            .next_navigation(&[], &seen, description, goal, &[], &[], false)
            .unwrap();
        assert_eq!(free.as_deref(), Some("Navigation countertop"));
    }

    #[test]
    fn kept_to_the_goal_every_step_keeps_to_the_parse() {
        let (mut m, _) = bundled();
        let description = "a dresser ahead, near; a desk lamp on the left, far";
        let goals = [
            "Examine the vase by lamplight.",
            "Inspect keys near a lit lamp.",
            "take the bowl to the lamp",
        ];
        m.set_keep_to_goal(false);
        let free: Vec<Vec<String>> = goals
            .iter()
            .map(|g| m.static_plan(&[], description, g).unwrap())
            .collect();
        m.set_keep_to_goal(true);
        assert!(m.keeps_to_goal());
        let mut left = 0;
        for (goal, free) in goals.iter().zip(&free) {
            let read = m.read_goal(goal).unwrap().unwrap();
            let filter = StepFilter::new(&read, planner::goal_steps::MIN_CONFIDENCE);
            left += free.iter().filter(|s| !filter.allows(s)).count();
            for width in [1, 3] {
                let plan = m.static_plan_beam(&[], description, goal, width).unwrap();
                assert!(!plan.is_empty(), "{goal}");
                for step in &plan {
                    assert!(filter.allows(step), "{goal}: {step} in {plan:?}");
                }
            }
            let step = m.next_step(&[], description, goal, &free[..1]).unwrap();
            assert!(filter.allows(&step), "{goal}: {step}");
        }
        assert!(left > 0, "free decoding kept to every parse: {free:?}");
        m.set_keep_to_goal(false);
        for (goal, plan) in goals.iter().zip(&free) {
            assert_eq!(&m.static_plan(&[], description, goal).unwrap(), plan);
        }
    }

    #[test]
    fn every_step_the_grammar_allows_is_spoken_distinctly() {
        let (m, constants) = bundled();
        let words = step_words(&constants);
        assert_eq!(
            words.speak("PutObject butterknife sinkbasin"),
            "PutObject butter knife sink basin"
        );
        // The grammar was built (no two steps tokenise alike) over every step.
        assert_eq!(m.grammar.steps().len(), grammar_steps(&constants).len());
    }
}
