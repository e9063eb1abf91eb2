//! From prompt to answer: embeddings of the 3D, goal and word tokens, the KV-cached forward
//! pass, the greedy "I saw", and greedy steps under the grammar.

use candle_core::{IndexOp, Tensor};

use super::goal::GoalEntry;
use super::{Query, SceneLlm};
use crate::decode::StepMask;
use crate::error::{PlannerError, Result};
use crate::model::{Cache, Ops, RowCache, RowDecoder};
use crate::prompt::NEXT_STEP;
use crate::saw_draft::MAX_DRAFT;
use crate::vocab;

/// Longest "I saw" answer, in tokens: plain texts are about half as long as grounded ones.
/// A description cut at the token cap, back to its last whole item (items are joined by "; ").
pub(super) fn whole_items(text: &str) -> &str {
    text.rfind("; ").map_or(text, |at| text[..at].trim_end())
}

/// The "; " between an "I saw"'s items, counted as its tokens are chosen.
pub(super) struct ItemCount<'a> {
    /// The tokens that hold a ";", sorted.
    ends: &'a [u32],
    separators: usize,
}

impl<'a> ItemCount<'a> {
    pub(super) fn new(ends: &'a [u32]) -> ItemCount<'a> {
        ItemCount {
            ends,
            separators: 0,
        }
    }

    /// Whether `t`, the next token, would open an item past [`crate::saw::MAX_OBJECTS`]: no
    /// training text names more objects, so the text ends before it (a model that repeats
    /// an item over and over stops there rather than at the token cap).
    pub(super) fn opens_too_many(&mut self, t: u32) -> bool {
        self.separators += usize::from(self.ends.binary_search(&t).is_ok());
        self.separators >= crate::saw::MAX_OBJECTS
    }
}

fn max_description_tokens(saw: crate::saw::SawFormat) -> usize {
    match saw {
        crate::saw::SawFormat::Plain => 64,
        crate::saw::SawFormat::Grounded => 128,
    }
}

impl SceneLlm {
    /// `[3D] features [/3D]` (if any) followed by the prompt's embeddings, as (T, H).
    pub(super) fn prefix(&self, features: &[f32], prompt: &str) -> Result<Tensor> {
        let text = vocab::encode(self.model.tokenizer(), prompt)?;
        self.model.inputs(&[], features, &text)
    }

    /// The planning query through the cache: the positions fed and the logits after them. The
    /// prompt is the goal's words, or `[goal] goal tokens [/goal]` before the rest; the row
    /// decoder starts from the goal block's keys and values, computed once per goal.
    pub(super) fn planning_start(
        &self,
        query: &Query<'_>,
        spoken: &[String],
        cache: &mut Cache,
    ) -> Result<(usize, Vec<f32>)> {
        let prompt = crate::prompt::planning_query(query.description, query.goal, spoken).after;
        let Some(encoder) = self
            .goal_encoder
            .as_ref()
            .filter(|_| self.reads_goal_tokens())
        else {
            let prefix = self.prefix(query.scene, &prompt)?;
            return Ok((prefix.dims()[0], self.next_logits(&prefix, 0, cache)?));
        };
        let GoalEntry {
            states,
            read,
            rows: goal_rows,
            ..
        } = self.goal_entry(encoder, query.goal)?;
        let mut rest = crate::prompt::without_task(&prompt, query.goal);
        if let Some(r) = read.as_ref().filter(|_| self.model.card().goal_parse) {
            rest = crate::prompt::with_goal_line(&rest, &r.parse.sentence());
        }
        let text = vocab::encode(self.model.tokenizer(), &rest)?;
        // Only the row decoder keeps the goal block's keys and values (`goal_rows`).
        match goal_rows {
            Some(goal_rows) => {
                cache.clear();
                cache.rows = (*goal_rows).clone();
                let at = cache.rows.len();
                let x = self.model.inputs(&[], query.scene, &text)?;
                Ok((at + x.dims()[0], self.next_logits(&x, at, cache)?))
            }
            None => {
                let prefix = self.model.inputs(&states, query.scene, &text)?;
                Ok((prefix.dims()[0], self.next_logits(&prefix, 0, cache)?))
            }
        }
    }

    /// The row decoder's cache after `[goal] goal tokens [/goal]` alone.
    pub(super) fn goal_rows(&self, states: &[f32]) -> Result<Option<RowCache>> {
        let Some(rows) = &self.rows else {
            return Ok(None);
        };
        let block = self.model.goal_block(states)?;
        let mut cache = RowCache::default();
        rows.forward(&block.flatten_all()?.to_vec1::<f32>()?, &mut cache)?;
        Ok(Some(cache))
    }

    pub(super) fn embed(&self, ids: &[u32]) -> Result<Tensor> {
        self.model.embed(ids)
    }

    /// Logits after `x` (T, H) at `pos`, through the cache: the head on the last row only
    /// (on every row of a 500-token prefill it would cost SmolLM2 a tenth of the pass).
    pub(super) fn next_logits(
        &self,
        x: &Tensor,
        pos: usize,
        cache: &mut Cache,
    ) -> Result<Vec<f32>> {
        let n = x.dims()[0];
        if let Some(rows) = &self.rows {
            let x = x.flatten_all()?.to_vec1::<f32>()?;
            return rows_logits(rows, &x, pos, cache);
        }
        let llama = &self.model.llama;
        // A position before the cache's end takes back what followed it, as on the rows.
        cache.truncate(pos)?;
        let hidden = llama.forward_hidden(&x.unsqueeze(0)?, pos, Some(cache), Ops::Fused)?;
        let last = hidden.i((0, n - 1))?.unsqueeze(0)?;
        Ok(llama.logits(&last)?.squeeze(0)?.to_vec1::<f32>()?)
    }

    /// [`SceneLlm::next_logits`] after the tokens `ids`.
    pub(super) fn next_logits_ids(
        &self,
        ids: &[u32],
        pos: usize,
        cache: &mut Cache,
    ) -> Result<Vec<f32>> {
        match &self.rows {
            Some(rows) => rows_logits(rows, &rows.embed(ids)?, pos, cache),
            None => self.next_logits(&self.embed(ids)?, pos, cache),
        }
    }

    /// The logits after each of `ids` fed at `pos`, one vector per token (a speculative pass).
    fn logits_of_each(&self, ids: &[u32], pos: usize, cache: &mut Cache) -> Result<Vec<Vec<f32>>> {
        let all = match &self.rows {
            Some(rows) => {
                if pos != cache.rows.len() {
                    cache.truncate(pos)?;
                }
                let hidden = rows.forward(&rows.embed(ids)?, &mut cache.rows)?;
                rows.logits(&hidden)
            }
            None => {
                cache.truncate(pos)?;
                let llama = &self.model.llama;
                let x = self.embed(ids)?.unsqueeze(0)?;
                let hidden = llama.forward_hidden(&x, pos, Some(cache), Ops::Fused)?;
                llama
                    .logits(&hidden.squeeze(0)?)?
                    .flatten_all()?
                    .to_vec1::<f32>()?
            }
        };
        let vocab = all.len() / ids.len().max(1);
        Ok(all.chunks(vocab.max(1)).map(<[f32]>::to_vec).collect())
    }

    /// The egocentric query: frame tokens, " I saw" → greedy text until the end token. With
    /// the checkpoint's draft ([`crate::saw_draft::SawDraft`]), each pass also checks the draft's guess of the
    /// tokens after it and keeps what the greedy choice agrees with: the same text in fewer
    /// passes.
    pub fn describe(&self, frame_features: &[f32]) -> Result<String> {
        Ok(self.describe_counted(frame_features)?.0)
    }

    /// [`SceneLlm::describe`] and the number of passes after the prompt's.
    pub fn describe_counted(&self, frame_features: &[f32]) -> Result<(String, usize)> {
        let prefix = self.prefix(frame_features, &crate::prompt::frame_query().after)?;
        let mut cache = Cache::default();
        let mut logits = self.next_logits(&prefix, 0, &mut cache)?;
        let mut out = Vec::new();
        let cap = max_description_tokens(self.model.card().saw);
        let eos = self.model.eos();
        let mut ended = false;
        let mut pos = prefix.dims()[0];
        let mut passes = 0;
        let mut items = ItemCount::new(&self.item_ends);
        'decoding: while out.len() < cap {
            let best = argmax(&logits).unwrap_or(eos);
            if best == eos || items.opens_too_many(best) {
                ended = true;
                break;
            }
            out.push(best);
            let room = (cap - out.len()).min(MAX_DRAFT);
            let guess = match &self.draft {
                Some(d) if room > 0 => d.propose(&out, room),
                _ => Vec::new(),
            };
            passes += 1;
            if guess.is_empty() {
                logits = self.next_logits_ids(&[best], pos, &mut cache)?;
                pos += 1;
                continue;
            }
            let fed: Vec<u32> = std::iter::once(best).chain(guess.iter().copied()).collect();
            let mut each = self.logits_of_each(&fed, pos, &mut cache)?.into_iter();
            pos += 1;
            logits = each.next().unwrap_or_default();
            for &g in &guess {
                // The greedy choice after what is kept so far: a guess it agrees with is kept,
                // and the logits after it are already computed.
                if argmax(&logits) != Some(g) {
                    break;
                }
                if items.opens_too_many(g) {
                    ended = true;
                    break 'decoding;
                }
                out.push(g);
                pos += 1;
                logits = each.next().unwrap_or_default();
            }
            // The positions of rejected guesses are taken back at the next pass.
        }
        let text = self
            .model
            .tokenizer()
            .decode(&out, true)
            .map_err(|e| PlannerError::Invalid(format!("decoding the description: {e}")))?;
        let text = if ended {
            text
        } else {
            whole_items(&text).to_string()
        };
        Ok((text, passes))
    }

    /// The planning query's greedy answer under the grammar, within `mask` if given.
    pub(super) fn answer(&self, query: &Query<'_>, mask: Option<&StepMask>) -> Result<String> {
        Ok(self.answer_and_next(query, mask, &|_| false)?.0)
    }

    /// [`SceneLlm::answer`], and where `peek` holds for the answer, the step the model
    /// would plan after it, on the same cache (as a static plan goes on).
    pub(super) fn answer_and_next(
        &self,
        query: &Query<'_>,
        mask: Option<&StepMask>,
        peek: &dyn Fn(&str) -> bool,
    ) -> Result<(String, Option<String>)> {
        let spoken: Vec<String> = query.done.iter().map(|s| self.words.speak(s)).collect();
        let mut cache = Cache::default();
        let (fed, logits) = self.planning_start(query, &spoken, &mut cache)?;
        let (step, tokens) = self.decode_step(logits, fed, &mut cache, mask)?;
        if !peek(&step) {
            return Ok((step, None));
        }
        let between = self.between_steps()?;
        let pos = fed + tokens;
        let logits = self.next_logits_ids(&between, pos, &mut cache)?;
        let (next, _) = self.decode_step(logits, pos + between.len(), &mut cache, mask)?;
        Ok((step, Some(next)))
    }

    /// The grammar's greedy step from `logits` (those after position `pos - 1`), feeding its
    /// tokens through the cache; returns the step and its token count.
    pub(super) fn decode_step(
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
                    (Some(&t), _) => self.next_logits_ids(&[t], pos + so_far.len() - 1, cache),
                    (None, None) => unreachable_logits(),
                })?;
        Ok((step, tokens.len()))
    }

    /// The tokens given between a completed step and the next: its closing token, then
    /// `. Next-step:`.
    pub(super) fn between_steps(&self) -> Result<Vec<u32>> {
        Ok(std::iter::once(self.step_end)
            .chain(vocab::encode(self.model.tokenizer(), NEXT_STEP)?)
            .collect())
    }
}

/// Logits after rows `x` fed at `pos` (0 starts afresh; a position before the cache's end
/// takes back what followed it).
fn rows_logits(rows: &RowDecoder, x: &[f32], pos: usize, cache: &mut Cache) -> Result<Vec<f32>> {
    if pos == 0 {
        cache.clear();
    }
    if pos != cache.rows.len() {
        cache.rows.truncate(pos);
        if pos != cache.rows.len() {
            return Err(PlannerError::Invalid(format!(
                "fed at position {pos}, but the cache holds {}",
                cache.rows.len()
            )));
        }
    }
    let hidden = rows.forward(x, &mut cache.rows)?;
    Ok(rows.last_logits(&hidden))
}

/// The greedy choice: the highest logit, the last of equals (as `Iterator::max_by` keeps it).
fn argmax(logits: &[f32]) -> Option<u32> {
    logits
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, _)| i as u32)
}

/// The grammar asks for the first logits once only; a second ask is a bug, reported as data.
fn unreachable_logits() -> Result<Vec<f32>> {
    Err(crate::PlannerError::Table {
        path: "<step grammar>".into(),
        message: "asked twice for a step's first logits".into(),
    })
}
