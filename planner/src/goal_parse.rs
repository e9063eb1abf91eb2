//! The goal's parameters read from the goal encoder's states: task type, object (and whether it
//! is sliced), destination (the lamp for look_at) and movable receptacle — FILM's language
//! module, as small heads over the frozen MiniLM.
//!
//! Why: the decoder reads the goal tokens poorly (a linear probe on the same states names the
//! object far more often than the decoder's plans do). The
//! parse is written into the planning prompt as a canonical sentence (` Goal: put a hot apple in
//! the fridge.`) that the decoder learns to copy from, beside the goal tokens themselves.
//!
//! The heads pool the tokens by attention, a learnt query each ([`Pooling::Attention`]): the
//! mean and max that parsers before pooled by keep no row's place, so only the encoder's context
//! told which place follows "from" and which "to", and "move the X from A to B" was often read
//! backwards.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Module, Tensor, D};
use candle_nn::{linear, Linear, Optimizer, VarBuilder, VarMap};
use envs::alfred::trajectory::PddlParams;
use serde::{Deserialize, Serialize};

use crate::semantic::class_phrase;
use crate::{PlannerError, Result};

/// The weights of a parser in a checkpoint folder, beside [`LABELS_FILE`].
pub const WEIGHTS_FILE: &str = "goal_parser.safetensors";
/// The parser's label names per head and its sizes.
pub const LABELS_FILE: &str = "goal_parser.json";

/// Width of the parser's hidden layer.
const HIDDEN: usize = 256;
const HEADS: [&str; 5] = ["task_type", "object", "sliced", "destination", "movable"];

/// A goal's parameters in ALFRED's class names (`""`: none).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct GoalParse {
    pub task_type: String,
    pub object: String,
    pub sliced: bool,
    /// The receptacle it ends in, or the lamp of look_at.
    pub destination: String,
    pub movable: String,
}

impl GoalParse {
    /// The parameters a trajectory's `pddl_params` give.
    pub fn from_params(task_type: &str, p: &PddlParams) -> GoalParse {
        let destination = if p.parent_target.is_empty() {
            &p.toggle_target
        } else {
            &p.parent_target
        };
        GoalParse {
            task_type: task_type.to_string(),
            object: p.object_target.clone(),
            sliced: p.object_sliced,
            destination: destination.clone(),
            movable: p.mrecep_target.clone(),
        }
    }

    fn labels(&self) -> [String; 5] {
        [
            self.task_type.clone(),
            self.object.clone(),
            if self.sliced { "yes" } else { "no" }.into(),
            self.destination.clone(),
            self.movable.clone(),
        ]
    }

    /// The parse as one canonical sentence in the class words, the words the steps use.
    pub fn sentence(&self) -> String {
        let words = |c: &str| class_phrase(c).to_lowercase();
        let object = if self.sliced {
            format!("sliced {}", words(&self.object))
        } else {
            words(&self.object)
        };
        let dest = words(&self.destination);
        match self.task_type.as_str() {
            "look_at_obj_in_light" => format!("look at the {object} under the {dest}"),
            "pick_two_obj_and_place" => format!("put two {object} in the {dest}"),
            "pick_and_place_with_movable_recep" if !self.movable.is_empty() => format!(
                "put the {object} in the {} in the {dest}",
                words(&self.movable)
            ),
            "pick_heat_then_place_in_recep" => format!("put a hot {object} in the {dest}"),
            "pick_cool_then_place_in_recep" => format!("put a cold {object} in the {dest}"),
            "pick_clean_then_place_in_recep" => format!("put a clean {object} in the {dest}"),
            _ => format!("put the {object} in the {dest}"),
        }
    }
}

/// Every annotated goal of an ALFRED split (`.jsonl.gz`) with its trajectory's parameters, in
/// the file's order: what a parser is fitted on and scored against.
pub fn annotated_goals(path: &Path) -> Result<Vec<(String, GoalParse)>> {
    let mut out = Vec::new();
    for record in envs::alfred::read_records(path)? {
        let t = record.parse()?;
        let params = t.pddl_params.clone().unwrap_or_default();
        let target = GoalParse::from_params(t.task_type.as_deref().unwrap_or(""), &params);
        for a in &t.turk_annotations.anns {
            out.push((a.task_desc.clone(), target.clone()));
        }
    }
    Ok(out)
}

/// A parse with each head's probability of its label (task type, object, sliced,
/// destination, movable).
#[derive(Clone, Debug, PartialEq)]
pub struct ReadGoal {
    pub parse: GoalParse,
    pub confidence: [f32; 5],
    /// Per head, every other label with its probability, most probable first.
    pub alternatives: Vec<Vec<(String, f32)>>,
}

/// How a parser did on the goals it was not fitted on.
#[derive(Clone, Debug)]
pub struct FitReport {
    pub held_out: usize,
    /// Share of held-out goals with every head right (NaN: fewer than ten goals, none held out).
    pub all_right: f64,
    /// Per head (task_type, object, sliced, destination, movable).
    pub per_head: Vec<(String, f64)>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct Labels {
    dim: usize,
    hidden: usize,
    heads: Vec<(String, Vec<String>)>,
    /// Every pair of labels that one training goal's parameters hold together: head i's label
    /// a with head j's label b, as `[i, a, j, b]` (i < j). Empty (parsers from before it): the
    /// heads are read independently.
    #[serde(default)]
    pairs: Vec<[u32; 4]>,
    /// How the token states become each head's input (parsers from before it: mean and max).
    #[serde(default)]
    pooling: Pooling,
}

/// How a parser pools a goal's token states.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pooling {
    /// One hidden layer over the mean and max of the states, shared by the heads. The mean
    /// and max keep no word's role: "from the desk to the shelf" pools as "from the shelf to
    /// the desk".
    #[default]
    MeanMax,
    /// A hidden layer per token, and per head a learnt query that weighs the tokens, beside
    /// their mean: the destination head can read the word after "to", the object head the
    /// one after "pick up".
    Attention,
}

/// How much less likely a parse is for each pair of its labels no training goal held together
/// (log units: e^-2, about 1/7). Soft, so that sure heads can still name a combination the
/// training split never posed: with floor plans held out of ALFRED train, most held-out goals
/// have every pair seen in the other plans, far fewer the whole tuple.
const UNSEEN_PAIR_LOG_PENALTY: f32 = 2.0;
/// Labels per head the joint reading weighs (the sliced head has two).
const CANDIDATES: usize = 4;

/// Each head's name and its labels, a label's id being its position.
type HeadLabels = Vec<(String, Vec<String>)>;

/// Each head's labels in the order the targets first name them, and per head each target's
/// label id (its position in that head's list).
fn label_ids(targets: &[GoalParse]) -> (HeadLabels, Vec<Vec<u32>>) {
    let mut heads: HeadLabels = HEADS.iter().map(|h| (h.to_string(), Vec::new())).collect();
    let mut index: Vec<HashMap<String, u32>> = vec![HashMap::new(); HEADS.len()];
    let mut y: Vec<Vec<u32>> = vec![Vec::new(); HEADS.len()];
    for t in targets {
        for (k, label) in t.labels().into_iter().enumerate() {
            let next = heads[k].1.len() as u32;
            let id = *index[k].entry(label.clone()).or_insert(next);
            if id == next {
                heads[k].1.push(label);
            }
            y[k].push(id);
        }
    }
    (heads, y)
}

/// The goals a fit learns from: their token states and, per head, each goal's label id.
struct FitSet<'a> {
    blocks: &'a [Vec<f32>],
    dim: usize,
    y: Vec<Vec<u32>>,
    device: Device,
}

impl FitSet<'_> {
    /// Goals a fit batch holds at most.
    const BATCH: usize = 512;
    /// Passes over the goals a training makes.
    const EPOCHS: usize = 30;

    /// The padded states and mask of goals `ids` ([`batch`]).
    fn rows_of(&self, ids: &[u32]) -> Result<(Tensor, Tensor)> {
        let picked: Vec<&[f32]> = ids
            .iter()
            .map(|&i| self.blocks[i as usize].as_slice())
            .collect();
        batch(&picked, self.dim, &self.device)
    }

    /// Batches (positions in `order`) of goals of like length, sorted within windows of
    /// eight batches, so that little of a batch is padding.
    fn by_length(&self, order: &[u32]) -> Vec<Vec<usize>> {
        let mut out = Vec::new();
        let positions: Vec<usize> = (0..order.len()).collect();
        for window in positions.chunks(8 * Self::BATCH) {
            let mut w = window.to_vec();
            w.sort_by_key(|&j| self.blocks[order[j] as usize].len());
            out.extend(w.chunks(Self::BATCH).map(<[usize]>::to_vec));
        }
        out
    }

    /// Trains `parser` (its variables are `varmap`'s) on goals `rows` with AdamW.
    fn train(&self, parser: &GoalParser, varmap: &VarMap, rows: &[u32]) -> Result<()> {
        let mut opt = candle_nn::AdamW::new(
            varmap.all_vars(),
            candle_nn::ParamsAdamW {
                lr: 2e-3,
                weight_decay: 0.01,
                ..Default::default()
            },
        )?;
        for epoch in 0..Self::EPOCHS {
            // A fixed shuffle per epoch (a stride walk), so a fit is reproducible.
            let n = rows.len();
            let stride = [7919usize, 104729, 1299709][epoch % 3];
            let order: Vec<u32> = (0..n).map(|i| rows[(i * stride + epoch) % n]).collect();
            for positions in self.by_length(&order) {
                let chunk: Vec<u32> = positions.iter().map(|&j| order[j]).collect();
                if let Some(l) = self.loss(parser, &chunk)? {
                    opt.backward_step(&l)?;
                }
            }
        }
        Ok(())
    }

    /// The heads' cross-entropies on goals `chunk`, summed in head order (`None`: no heads).
    fn loss(&self, parser: &GoalParser, chunk: &[u32]) -> Result<Option<Tensor>> {
        let (xb, mb) = self.rows_of(chunk)?;
        let mut loss: Option<Tensor> = None;
        for (k, logits) in parser.logits(&xb, &mb)?.into_iter().enumerate() {
            let yk: Vec<u32> = chunk.iter().map(|&i| self.y[k][i as usize]).collect();
            let l = candle_nn::loss::cross_entropy(
                &logits,
                &Tensor::new(yk.as_slice(), &self.device)?,
            )?;
            loss = Some(match loss {
                Some(s) => (s + l)?,
                None => l,
            });
        }
        Ok(loss)
    }

    /// The share of goals `rows` that `parser` gets right on every head, and per head (NaN
    /// when `rows` is empty).
    fn score(&self, parser: &GoalParser, rows: &[u32]) -> Result<(f64, Vec<f64>)> {
        if rows.is_empty() {
            return Ok((f64::NAN, vec![f64::NAN; HEADS.len()]));
        }
        let preds = self.predict(parser, rows)?;
        let y = &self.y;
        let n = rows.len().max(1) as f64;
        let per: Vec<f64> = (0..HEADS.len())
            .map(|k| {
                rows.iter()
                    .zip(&preds[k])
                    .filter(|(&i, &p)| y[k][i as usize] == p)
                    .count() as f64
                    / n
            })
            .collect();
        let all = (0..rows.len())
            .filter(|&r| (0..HEADS.len()).all(|k| y[k][rows[r] as usize] == preds[k][r]))
            .count() as f64
            / n;
        Ok((all, per))
    }

    /// Per head, the label `parser` predicts for each goal of `rows`, in their order.
    fn predict(&self, parser: &GoalParser, rows: &[u32]) -> Result<Vec<Vec<u32>>> {
        let mut preds: Vec<Vec<u32>> = vec![vec![0; rows.len()]; HEADS.len()];
        for positions in self.by_length(rows) {
            let chunk: Vec<u32> = positions.iter().map(|&j| rows[j]).collect();
            let (xb, mb) = self.rows_of(&chunk)?;
            for (k, l) in parser.logits(&xb, &mb)?.iter().enumerate() {
                let l = l.argmax(D::Minus1)?.to_vec1::<u32>()?;
                for (&j, p) in positions.iter().zip(l) {
                    preds[k][j] = p;
                }
            }
        }
        Ok(preds)
    }
}

/// Goals' token states (each T × dim, row-major) padded to the longest, B × T × dim, with a
/// mask of their real rows, B × T × 1 (a goal without rows gets one zero row).
fn batch(blocks: &[&[f32]], dim: usize, device: &Device) -> Result<(Tensor, Tensor)> {
    let rows = |b: &[f32]| (b.len() / dim.max(1)).max(1);
    let t = blocks.iter().map(|b| rows(b)).max().unwrap_or(1);
    let mut states = vec![0.0f32; blocks.len() * t * dim];
    let mut mask = vec![0.0f32; blocks.len() * t];
    for (i, b) in blocks.iter().enumerate() {
        let n = b.len() / dim.max(1) * dim;
        states[i * t * dim..i * t * dim + n].copy_from_slice(&b[..n]);
        mask[i * t..i * t + rows(b)].fill(1.0);
    }
    Ok((
        Tensor::from_vec(states, (blocks.len(), t, dim), device)?,
        Tensor::from_vec(mask, (blocks.len(), t, 1), device)?,
    ))
}

/// The mean of `x` (B × T × D) over its masked rows, B × D.
fn masked_mean(x: &Tensor, mask: &Tensor) -> Result<Tensor> {
    Ok(x.broadcast_mul(mask)?
        .sum(1)?
        .broadcast_div(&mask.sum(1)?)?)
}

/// `x` (B × T × K) with its padded rows pushed to −1e9, for a max or a softmax over T.
fn masked_low(x: &Tensor, mask: &Tensor) -> Result<Tensor> {
    Ok(x.broadcast_add(&((mask - 1.0)? * 1e9)?)?)
}

/// A hidden layer and five heads over the pooled states.
pub struct GoalParser {
    labels: Labels,
    hidden: Linear,
    /// Attention pooling: one query per head, heads × hidden.
    queries: Option<Tensor>,
    heads: Vec<Linear>,
    device: Device,
}

impl GoalParser {
    fn build(labels: Labels, varmap: &VarMap, device: &Device) -> Result<GoalParser> {
        let vb = VarBuilder::from_varmap(varmap, DType::F32, device);
        let (hidden, queries) = match labels.pooling {
            Pooling::MeanMax => (
                linear(2 * labels.dim, labels.hidden, vb.pp("hidden"))?,
                None,
            ),
            Pooling::Attention => (
                linear(labels.dim, labels.hidden, vb.pp("hidden"))?,
                Some(vb.get_with_hints(
                    (HEADS.len(), labels.hidden),
                    "queries",
                    candle_nn::init::DEFAULT_KAIMING_NORMAL,
                )?),
            ),
        };
        let head_in = Self::head_width(&labels);
        let heads = labels
            .heads
            .iter()
            .map(|(name, names)| linear(head_in, names.len(), vb.pp(name)))
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(GoalParser {
            labels,
            hidden,
            queries,
            heads,
            device: device.clone(),
        })
    }

    /// The width of each head's input: the hidden layer, or with attention its weighted
    /// tokens beside their mean.
    fn head_width(labels: &Labels) -> usize {
        match labels.pooling {
            Pooling::MeanMax => labels.hidden,
            Pooling::Attention => 2 * labels.hidden,
        }
    }

    /// How this parser pools.
    pub fn pooling(&self) -> Pooling {
        self.labels.pooling
    }

    /// Records which labels the `targets` hold together, for the joint reading.
    pub fn learn_pairs(&mut self, targets: &[GoalParse]) {
        let index: Vec<HashMap<&str, u32>> = self
            .labels
            .heads
            .iter()
            .map(|(_, l)| {
                l.iter()
                    .enumerate()
                    .map(|(i, s)| (s.as_str(), i as u32))
                    .collect()
            })
            .collect();
        let mut pairs = std::collections::BTreeSet::new();
        for t in targets {
            let labels = t.labels();
            let ids: Vec<Option<u32>> = labels
                .iter()
                .zip(&index)
                .map(|(l, ix)| ix.get(l.as_str()).copied())
                .collect();
            for i in 0..ids.len() {
                for j in i + 1..ids.len() {
                    if let (Some(a), Some(b)) = (ids[i], ids[j]) {
                        pairs.insert([i as u32, a, j as u32, b]);
                    }
                }
            }
        }
        self.labels.pairs = pairs.into_iter().collect();
    }

    /// Whether the parser reads the heads jointly (it has learnt which labels go together).
    pub fn reads_jointly(&self) -> bool {
        !self.labels.pairs.is_empty()
    }

    /// Each head's logits (B × labels) for padded states and their mask ([`batch`]).
    fn logits(&self, states: &Tensor, mask: &Tensor) -> Result<Vec<Tensor>> {
        let Some(queries) = &self.queries else {
            let max = masked_low(states, mask)?.max(1)?;
            let pooled = Tensor::cat(&[masked_mean(states, mask)?, max], 1)?;
            let h = self.hidden.forward(&pooled)?.relu()?;
            return Ok(self
                .heads
                .iter()
                .map(|head| head.forward(&h))
                .collect::<candle_core::Result<Vec<_>>>()?);
        };
        let h = self.hidden.forward(states)?.relu()?;
        let scale = (self.labels.hidden as f64).sqrt();
        let scores = (h.broadcast_matmul(&queries.t()?)? / scale)?;
        let weights = candle_nn::ops::softmax(&masked_low(&scores, mask)?, 1)?;
        // B × heads × hidden: each head's weighted tokens.
        let read = weights.transpose(1, 2)?.contiguous()?.matmul(&h)?;
        let mean = masked_mean(&h, mask)?;
        self.heads
            .iter()
            .enumerate()
            .map(|(k, head)| {
                let x = Tensor::cat(&[read.narrow(1, k, 1)?.squeeze(1)?, mean.clone()], 1)?;
                Ok(head.forward(&x)?)
            })
            .collect()
    }

    /// Fits the heads on goals' token states (`blocks[i]`: T × `dim`) and their parameters.
    /// Every tenth goal is held out to report on, then used too.
    pub fn fit(
        blocks: &[Vec<f32>],
        dim: usize,
        targets: &[GoalParse],
        pooling: Pooling,
    ) -> Result<(Self, FitReport)> {
        if blocks.len() != targets.len() || blocks.is_empty() || dim == 0 {
            return Err(PlannerError::Table {
                path: PathBuf::from(WEIGHTS_FILE),
                message: format!(
                    "cannot fit a goal parser on {} goals with {} targets of width {dim}",
                    blocks.len(),
                    targets.len()
                ),
            });
        }
        let (heads, y) = label_ids(targets);
        let set = FitSet {
            blocks,
            dim,
            y,
            device: Device::Cpu,
        };
        let labels = Labels {
            dim,
            hidden: HIDDEN,
            heads,
            pairs: Vec::new(),
            pooling,
        };
        let held: Vec<u32> = (0..blocks.len() as u32).filter(|i| i % 10 == 9).collect();
        let kept: Vec<u32> = (0..blocks.len() as u32).filter(|i| i % 10 != 9).collect();
        let varmap = VarMap::new();
        let parser = GoalParser::build(labels, &varmap, &set.device)?;
        set.train(&parser, &varmap, &kept)?;
        let (all_right, per) = set.score(&parser, &held)?;
        let report = FitReport {
            held_out: held.len(),
            all_right,
            per_head: HEADS.iter().map(|h| h.to_string()).zip(per).collect(),
        };
        // The report stands; the parser that ships has seen every goal.
        let all: Vec<u32> = (0..blocks.len() as u32).collect();
        let varmap = VarMap::new();
        let mut parser = GoalParser::build(parser.labels, &varmap, &set.device)?;
        set.train(&parser, &varmap, &all)?;
        parser.learn_pairs(targets);
        Ok((parser, report))
    }

    /// Each head's log-probabilities over its labels for one goal (its token states, T × dim),
    /// in the order of [`GoalParser::labels_of`].
    pub fn log_probs(&self, states: &[f32]) -> Result<Vec<Vec<f32>>> {
        let dim = self.labels.dim;
        if states.is_empty() || !states.len().is_multiple_of(dim) {
            return Err(PlannerError::Table {
                path: PathBuf::from(LABELS_FILE),
                message: format!(
                    "goal states of {} values do not make rows of {dim}",
                    states.len()
                ),
            });
        }
        let (x, mask) = batch(&[states], dim, &self.device)?;
        self.logits(&x, &mask)?
            .iter()
            .map(|l| {
                Ok(candle_nn::ops::log_softmax(l, D::Minus1)?
                    .squeeze(0)?
                    .to_vec1::<f32>()?)
            })
            .collect()
    }

    /// The label names of head `k` (task_type, object, sliced, destination, movable).
    pub fn labels_of(&self, k: usize) -> &[String] {
        self.labels.heads.get(k).map_or(&[], |(_, l)| l.as_slice())
    }

    /// The most probable parameters of one goal (its token states, T × dim).
    pub fn parse(&self, states: &[f32]) -> Result<GoalParse> {
        Ok(self.read(states)?.parse)
    }

    /// [`GoalParser::parse`] with how sure each head is. With learnt pairs, the heads are read
    /// jointly: among each head's few most probable labels, the combination of the highest
    /// summed log-probability, less [`UNSEEN_PAIR_LOG_PENALTY`] for each pair of its labels no
    /// training goal held (a look_at task with a movable receptacle, a lamp as a fridge's
    /// content). Each head's confidence is its probability of the label chosen.
    pub fn read(&self, states: &[f32]) -> Result<ReadGoal> {
        let lp = self.log_probs(states)?;
        let ranked: Vec<Vec<u32>> = lp
            .iter()
            .map(|l| {
                let mut ids: Vec<u32> = (0..l.len() as u32).collect();
                ids.sort_by(|&a, &b| l[b as usize].total_cmp(&l[a as usize]).then(a.cmp(&b)));
                ids.truncate(if self.reads_jointly() { CANDIDATES } else { 1 });
                ids
            })
            .collect();
        let pairs: std::collections::HashSet<[u32; 4]> =
            self.labels.pairs.iter().copied().collect();
        // Every combination of the candidates (at most 4 × 4 × 2 × 4 × 4 = 512).
        let mut best: Option<(f32, Vec<u32>)> = None;
        let mut choice = vec![0usize; ranked.len()];
        loop {
            let ids: Vec<u32> = choice.iter().zip(&ranked).map(|(&c, r)| r[c]).collect();
            let mut score: f32 = ids.iter().zip(&lp).map(|(&i, l)| l[i as usize]).sum();
            if self.reads_jointly() {
                for i in 0..ids.len() {
                    for j in i + 1..ids.len() {
                        if !pairs.contains(&[i as u32, ids[i], j as u32, ids[j]]) {
                            score -= UNSEEN_PAIR_LOG_PENALTY;
                        }
                    }
                }
            }
            if best.as_ref().is_none_or(|(b, _)| score > *b) {
                best = Some((score, ids));
            }
            // The next combination, odometer order.
            let mut k = 0;
            while k < choice.len() {
                choice[k] += 1;
                if choice[k] < ranked[k].len() {
                    break;
                }
                choice[k] = 0;
                k += 1;
            }
            if k == choice.len() {
                break;
            }
        }
        let ids = best.map(|b| b.1).unwrap_or_default();
        let label = |k: usize| -> String {
            ids.get(k)
                .and_then(|&i| self.labels_of(k).get(i as usize))
                .cloned()
                .unwrap_or_default()
        };
        let alternatives: Vec<Vec<(String, f32)>> = lp
            .iter()
            .enumerate()
            .map(|(k, l)| {
                let chosen = ids.get(k).copied();
                let mut alts: Vec<(String, f32)> = l
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| Some(*i as u32) != chosen)
                    .map(|(i, v)| {
                        (
                            self.labels_of(k).get(i).cloned().unwrap_or_default(),
                            v.exp(),
                        )
                    })
                    .collect();
                alts.sort_by(|a, b| b.1.total_cmp(&a.1));
                alts.truncate(CANDIDATES);
                alts
            })
            .collect();
        let mut confidence = [0.0f32; 5];
        for (k, c) in confidence.iter_mut().enumerate() {
            *c = match (ids.get(k), lp.get(k)) {
                (Some(&i), Some(l)) => l.get(i as usize).map_or(0.0, |v| v.exp()),
                _ => 0.0,
            };
        }
        Ok(ReadGoal {
            parse: GoalParse {
                task_type: label(0),
                object: label(1),
                sliced: label(2) == "yes",
                destination: label(3),
                movable: label(4),
            },
            confidence,
            alternatives,
        })
    }

    /// Writes [`WEIGHTS_FILE`] and [`LABELS_FILE`] into `dir`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let mut tensors: HashMap<String, Tensor> = HashMap::new();
        tensors.insert("hidden.weight".into(), self.hidden.weight().clone());
        if let Some(q) = &self.queries {
            tensors.insert("queries".into(), q.clone());
        }
        if let Some(b) = self.hidden.bias() {
            tensors.insert("hidden.bias".into(), b.clone());
        }
        for ((name, _), head) in self.labels.heads.iter().zip(&self.heads) {
            tensors.insert(format!("{name}.weight"), head.weight().clone());
            if let Some(b) = head.bias() {
                tensors.insert(format!("{name}.bias"), b.clone());
            }
        }
        let weights = dir.join(WEIGHTS_FILE);
        candle_core::safetensors::save(&tensors, &weights)?;
        let labels = dir.join(LABELS_FILE);
        let text = serde_json::to_string(&self.labels).map_err(|e| PlannerError::Table {
            path: labels.clone(),
            message: e.to_string(),
        })?;
        std::fs::write(&labels, text).map_err(|source| PlannerError::Io {
            path: labels,
            source,
        })
    }

    /// Whether `dir` holds a parser.
    pub fn exists(dir: &Path) -> bool {
        dir.join(WEIGHTS_FILE).exists() && dir.join(LABELS_FILE).exists()
    }

    /// Reads a parser written by [`GoalParser::save`].
    pub fn load(dir: &Path) -> Result<GoalParser> {
        let labels_path = dir.join(LABELS_FILE);
        let text = std::fs::read_to_string(&labels_path).map_err(|source| PlannerError::Io {
            path: labels_path.clone(),
            source,
        })?;
        let bad = |message: String| PlannerError::Table {
            path: labels_path.clone(),
            message,
        };
        let labels: Labels = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        let names: Vec<&str> = labels.heads.iter().map(|(n, _)| n.as_str()).collect();
        if names != HEADS || labels.dim == 0 || labels.hidden == 0 {
            return Err(bad(format!(
                "heads {names:?} of width {} and hidden size {}: expected {HEADS:?}, both positive",
                labels.dim, labels.hidden
            )));
        }
        if let Some((name, _)) = labels.heads.iter().find(|(_, l)| l.is_empty()) {
            return Err(bad(format!("head {name} has no labels")));
        }
        let size = |h: u32| {
            labels
                .heads
                .get(h as usize)
                .map_or(0, |(_, l)| l.len() as u32)
        };
        if let Some(p) = labels
            .pairs
            .iter()
            .find(|[i, a, j, b]| i >= j || *a >= size(*i) || *b >= size(*j))
        {
            return Err(bad(format!(
                "pair {p:?} names no two heads' labels (heads i < j, labels within each head)"
            )));
        }
        let weights = dir.join(WEIGHTS_FILE);
        let tensors = candle_core::safetensors::load(&weights, &Device::Cpu)?;
        let get = |name: &str, shape: &[usize]| -> Result<Tensor> {
            let t = tensors.get(name).ok_or_else(|| PlannerError::Table {
                path: weights.clone(),
                message: format!("no tensor {name}"),
            })?;
            if t.dims() != shape {
                return Err(PlannerError::Table {
                    path: weights.clone(),
                    message: format!("{name} is {:?}, expected {shape:?}", t.dims()),
                });
            }
            Ok(t.to_dtype(DType::F32)?)
        };
        let (input, queries) = match labels.pooling {
            Pooling::MeanMax => (2 * labels.dim, None),
            Pooling::Attention => (
                labels.dim,
                Some(get("queries", &[HEADS.len(), labels.hidden])?),
            ),
        };
        let hidden = Linear::new(
            get("hidden.weight", &[labels.hidden, input])?,
            Some(get("hidden.bias", &[labels.hidden])?),
        );
        let head_in = Self::head_width(&labels);
        let heads = labels
            .heads
            .iter()
            .map(|(name, l)| {
                Ok(Linear::new(
                    get(&format!("{name}.weight"), &[l.len(), head_in])?,
                    Some(get(&format!("{name}.bias"), &[l.len()])?),
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(GoalParser {
            labels,
            hidden,
            queries,
            heads,
            device: Device::Cpu,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(object: &str, parent: &str, toggle: &str, mrecep: &str, sliced: bool) -> PddlParams {
        PddlParams::new(object, parent, toggle, mrecep, sliced)
    }

    #[test]
    fn sentences_name_every_parameter_in_the_class_words() {
        let p = GoalParse::from_params(
            "pick_heat_then_place_in_recep",
            &params("Apple", "CounterTop", "", "", true),
        );
        assert_eq!(p.sentence(), "put a hot sliced apple in the counter top");
        let p = GoalParse::from_params(
            "look_at_obj_in_light",
            &params("AlarmClock", "", "DeskLamp", "", false),
        );
        assert_eq!(p.destination, "DeskLamp");
        assert_eq!(p.sentence(), "look at the alarm clock under the desk lamp");
        let p = GoalParse::from_params(
            "pick_and_place_with_movable_recep",
            &params("Pen", "Desk", "", "Mug", false),
        );
        assert_eq!(p.sentence(), "put the pen in the mug in the desk");
        let p = GoalParse::from_params(
            "pick_two_obj_and_place",
            &params("CD", "Safe", "", "", false),
        );
        assert_eq!(p.sentence(), "put two cd in the safe");
    }

    /// Goals whose token states carry their parameters in fixed directions: the parser must
    /// find them, name the held-out ones and read back the same after a save and load.
    #[test]
    fn a_parser_learns_parameters_carried_by_the_states_and_survives_a_save() {
        let dim = 8;
        let objects = ["Apple", "Mug", "Book"];
        let dests = ["Fridge", "Sink", "Desk", "Shelf"];
        let mut blocks = Vec::new();
        let mut targets = Vec::new();
        for i in 0..240usize {
            let (o, d) = (i % 3, (i / 3) % 4);
            let sliced = i % 5 == 0;
            let mut states = Vec::new();
            // Three tokens: one names the object, one the destination, one is noise.
            for t in 0..3 {
                let mut row = vec![0.05 * ((i * 7 + t * 3) % 11) as f32; dim];
                match t {
                    0 => row[o] = 3.0,
                    1 => row[3 + d] = 3.0,
                    _ => row[7] = if sliced { 3.0 } else { -3.0 },
                }
                states.extend(row);
            }
            blocks.push(states);
            targets.push(GoalParse::from_params(
                "pick_and_place_simple",
                &params(objects[o], dests[d], "", "", sliced),
            ));
        }
        let (parser, report) = GoalParser::fit(&blocks, dim, &targets, Pooling::MeanMax).unwrap();
        assert_eq!(report.held_out, 24);
        assert!(report.all_right > 0.95, "{report:?}");
        let dir = tempfile::tempdir().unwrap();
        parser.save(dir.path()).unwrap();
        let back = GoalParser::load(dir.path()).unwrap();
        for (b, t) in blocks.iter().zip(&targets).take(30) {
            assert_eq!(&back.parse(b).unwrap(), t);
            assert_eq!(parser.parse(b).unwrap(), back.parse(b).unwrap());
        }
        assert!(back.parse(&[0.0; 5]).is_err(), "5 values are not rows of 8");
        std::fs::write(dir.path().join(LABELS_FILE), "{\"dim\":0}").unwrap();
        let err = GoalParser::load(dir.path()).err().unwrap().to_string();
        assert!(err.contains(LABELS_FILE), "{err}");
    }

    /// "From A to B" against "from B to A": the same two place words, each row marked by the
    /// word before it (+1 after "to", −1 after "from"). Swapped goals have the same mean and
    /// max, and every pair is posed both ways equally often, so a mean-max parser names the
    /// destination of at most half the goals; attention reads the row after "to".
    #[test]
    fn attention_reads_which_place_the_goal_moves_to() {
        let dim = 5;
        let places = ["Desk", "Shelf", "Sofa", "Bed"];
        let mut blocks = Vec::new();
        let mut targets = Vec::new();
        for i in 0..3840usize {
            let (from, to) = (i % 4, (i % 4 + 1 + (i / 4) % 3) % 4);
            let mut states = Vec::new();
            for (place, role) in [(from, -1.0), (to, 1.0)] {
                let mut row = vec![0.0f32; dim];
                row[place] = 1.0;
                row[4] = role;
                states.extend(row);
            }
            // Word order varies too: half the goals name the destination first.
            if (i / 12) % 2 == 1 {
                states.rotate_left(dim);
            }
            blocks.push(states);
            targets.push(GoalParse::from_params(
                "pick_and_place_simple",
                &params("Book", places[to], "", "", false),
            ));
        }
        let right = |pooling| {
            let (parser, _) = GoalParser::fit(&blocks, dim, &targets, pooling).unwrap();
            let n = blocks
                .iter()
                .zip(&targets)
                .filter(|(b, t)| parser.parse(b).unwrap().destination == t.destination)
                .count();
            n as f64 / blocks.len() as f64
        };
        let mean_max = right(Pooling::MeanMax);
        assert!(
            mean_max <= 0.5,
            "mean-max cannot tell them apart: {mean_max}"
        );
        let attention = right(Pooling::Attention);
        assert!(attention > 0.99, "attention reads the role: {attention}");
    }

    /// A parser written by hand: the object head scores Apple by the first feature and Mug by
    /// the second, the destination head Fridge by the third and Desk by the fourth.
    fn hand_parser(dir: &Path, pairs: Vec<[u32; 4]>) -> GoalParser {
        let one = |l: &str| vec![l.to_string()];
        let labels = Labels {
            dim: 4,
            hidden: 8,
            heads: vec![
                ("task_type".into(), one("pick_and_place_simple")),
                ("object".into(), vec!["Apple".into(), "Mug".into()]),
                ("sliced".into(), one("no")),
                ("destination".into(), vec!["Fridge".into(), "Desk".into()]),
                ("movable".into(), one("")),
            ],
            pairs,
            pooling: Pooling::MeanMax,
        };
        let dev = Device::Cpu;
        let mut t: HashMap<String, Tensor> = HashMap::new();
        let eye: Vec<f32> = (0..64)
            .map(|i| if i % 9 == 0 { 1.0 } else { 0.0 })
            .collect();
        t.insert(
            "hidden.weight".into(),
            Tensor::from_vec(eye, (8, 8), &dev).unwrap(),
        );
        t.insert(
            "hidden.bias".into(),
            Tensor::zeros(8, DType::F32, &dev).unwrap(),
        );
        let pick = |rows: &[usize]| {
            let mut w = vec![0.0f32; rows.len() * 8];
            for (r, &c) in rows.iter().enumerate() {
                w[r * 8 + c] = 1.0;
            }
            Tensor::from_vec(w, (rows.len(), 8), &dev).unwrap()
        };
        for (name, rows) in [
            ("task_type", vec![]),
            ("object", vec![0, 1]),
            ("sliced", vec![]),
            ("destination", vec![2, 3]),
            ("movable", vec![]),
        ] {
            let n = rows.len().max(1);
            let w = if rows.is_empty() {
                Tensor::zeros((1, 8), DType::F32, &dev).unwrap()
            } else {
                pick(&rows)
            };
            t.insert(format!("{name}.weight"), w);
            t.insert(
                format!("{name}.bias"),
                Tensor::zeros(n, DType::F32, &dev).unwrap(),
            );
        }
        candle_core::safetensors::save(&t, dir.join(WEIGHTS_FILE)).unwrap();
        std::fs::write(
            dir.join(LABELS_FILE),
            serde_json::to_string(&labels).unwrap(),
        )
        .unwrap();
        GoalParser::load(dir).unwrap()
    }

    /// The heads alone read Apple (1.2 against Mug's 1.0) and Desk; no training goal put an
    /// apple on the desk, so the joint reading takes the mug: log p(Mug) − log p(Apple) = −0.2
    /// is less than the pair's penalty of 2. A parser without pairs reads the heads alone.
    #[test]
    fn the_joint_reading_prefers_labels_training_goals_held_together() {
        let states = [1.2f32, 1.0, 0.0, 3.0];
        let dir = tempfile::tempdir().unwrap();
        let alone = hand_parser(dir.path(), Vec::new());
        assert!(!alone.reads_jointly());
        let r = alone.read(&states).unwrap();
        assert_eq!(
            (r.parse.object.as_str(), r.parse.destination.as_str()),
            ("Apple", "Desk")
        );
        let p_apple = 1.2f32.exp() / (1.2f32.exp() + 1.0f32.exp());
        assert!(
            (r.confidence[1] - p_apple).abs() < 1e-5,
            "{:?}",
            r.confidence
        );
        // Apple with Fridge, Mug with Desk: the pairs the training goals held.
        let joint = hand_parser(dir.path(), vec![[1, 0, 3, 0], [1, 1, 3, 1]]);
        assert!(joint.reads_jointly());
        let r = joint.read(&states).unwrap();
        assert_eq!(
            (r.parse.object.as_str(), r.parse.destination.as_str()),
            ("Mug", "Desk")
        );
        assert!(
            (r.confidence[1] - (1.0 - p_apple)).abs() < 1e-5,
            "{:?}",
            r.confidence
        );
        assert_eq!(joint.parse(&states).unwrap(), r.parse);
        // A clear apple stays an apple even on the desk: the penalty is soft.
        let r = joint.read(&[4.0, 1.0, 0.0, 3.0]).unwrap();
        assert_eq!(r.parse.object, "Apple");
        // A pair naming a label the head does not have is refused, naming the file.
        let bad = Labels {
            pairs: vec![[1, 5, 3, 0]],
            ..joint.labels.clone()
        };
        std::fs::write(
            dir.path().join(LABELS_FILE),
            serde_json::to_string(&bad).unwrap(),
        )
        .unwrap();
        let err = GoalParser::load(dir.path()).err().unwrap().to_string();
        assert!(err.contains(LABELS_FILE) && err.contains("pair"), "{err}");
    }

    /// Fitting learns the pairs of its targets: every target's own labels are pairs.
    #[test]
    fn fitting_learns_every_pair_of_its_targets() {
        let targets: Vec<GoalParse> = (0..20)
            .map(|i| {
                GoalParse::from_params(
                    "pick_and_place_simple",
                    &params(
                        ["Apple", "Mug"][i % 2],
                        ["Fridge", "Desk"][i % 2],
                        "",
                        "",
                        false,
                    ),
                )
            })
            .collect();
        let blocks: Vec<Vec<f32>> = (0..20)
            .map(|i| vec![(i % 2) as f32, 1.0 - (i % 2) as f32])
            .collect();
        let (parser, _) = GoalParser::fit(&blocks, 2, &targets, Pooling::MeanMax).unwrap();
        // 5 heads: 10 head pairs per target; the two targets share the 3 pairs among task
        // type, sliced and movable, which each have one label here.
        assert_eq!(parser.labels.pairs.len(), 17);
        for t in &targets[..2] {
            assert_eq!(
                &parser
                    .parse(&blocks[targets.iter().position(|x| x == t).unwrap()])
                    .unwrap(),
                t
            );
        }
    }
}
