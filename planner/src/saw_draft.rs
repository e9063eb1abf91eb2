//! The draft of speculative decoding for "I saw" texts: an n-gram table over the checkpoint's
//! own token ids, counted on the frame–language answers it was trained on.
//!
//! "I saw" texts repeat a small phrase book (`, on the left, near; a`, `on the countertop`), so
//! the table guesses several tokens ahead; one pass of the model over the guess checks them all
//! and keeps the prefix its greedy choice agrees with. The answer is the greedy one; only the
//! number of passes changes (prompt-lookup and n-gram drafting, as llama.cpp's `lookup`).

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::data::{PlanningPair, FRAME_PAIR};
use crate::error::{PlannerError, Result};

/// The file beside a checkpoint's goal parser (its folder's top, or a flat bundled folder).
pub const FILE: &str = "saw_draft.json";

/// Longest context the table keys on.
const ORDER: usize = 4;
/// A continuation seen fewer times is no guess.
const MIN_COUNT: u32 = 2;
/// A guess stops where the product of its tokens' shares (count over the context's total)
/// falls below this: a long unlikely guess costs a wider pass for nothing.
const MIN_CHANCE: f32 = 0.3;
/// Longest guess: candle's quantised matmul reads each weight once per 16 rows.
pub const MAX_DRAFT: usize = 8;

/// One context's most frequent continuation.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
struct Entry {
    context: Vec<u32>,
    next: u32,
    /// Times `next` followed `context`, and times anything did.
    count: u32,
    total: u32,
}

#[derive(Serialize, Deserialize)]
struct Stored {
    order: usize,
    entries: Vec<Entry>,
}

/// The n-gram table: for each context of 1..=[`ORDER`] tokens, its most frequent next token
/// and that token's share.
#[derive(Clone, Debug, Default)]
pub struct SawDraft {
    order: usize,
    next: HashMap<Vec<u32>, (u32, f32)>,
    entries: Vec<Entry>,
}

impl SawDraft {
    /// Count the table on token sequences (each an "I saw" answer as the model spells it).
    pub fn count<'a>(texts: impl IntoIterator<Item = &'a [u32]>) -> SawDraft {
        let mut counts: HashMap<Vec<u32>, HashMap<u32, u32>> = HashMap::new();
        for ids in texts {
            for i in 1..ids.len() {
                for n in 1..=ORDER.min(i) {
                    *counts
                        .entry(ids[i - n..i].to_vec())
                        .or_default()
                        .entry(ids[i])
                        .or_default() += 1;
                }
            }
        }
        let mut entries: Vec<Entry> = counts
            .into_iter()
            .filter_map(|(context, next)| {
                let total = next.values().sum();
                // The most frequent, the smallest id of equals: the same table on every run.
                let (&id, &count) = next.iter().max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0)))?;
                (count >= MIN_COUNT).then_some(Entry {
                    context,
                    next: id,
                    count,
                    total,
                })
            })
            .collect();
        entries.sort_by(|a, b| a.context.cmp(&b.context));
        SawDraft::from_entries(ORDER, entries)
    }

    /// The table of the frame pairs' answers among `pairs`, spelt as training spells them.
    pub fn of_pairs<'a>(
        tokenizer: &tokenizers::Tokenizer,
        pairs: impl IntoIterator<Item = &'a PlanningPair>,
    ) -> Result<SawDraft> {
        let texts = pairs
            .into_iter()
            .filter(|p| p.task_type == FRAME_PAIR)
            .map(|p| crate::vocab::encode(tokenizer, &p.answer))
            .collect::<Result<Vec<_>>>()?;
        Ok(SawDraft::count(texts.iter().map(Vec::as_slice)))
    }

    fn from_entries(order: usize, entries: Vec<Entry>) -> SawDraft {
        let next = entries
            .iter()
            .map(|e| {
                (
                    e.context.clone(),
                    (e.next, e.count as f32 / e.total.max(1) as f32),
                )
            })
            .collect();
        SawDraft {
            order,
            next,
            entries,
        }
    }

    /// Contexts in the table.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The guess after `text`: up to `max` tokens, each the continuation of the longest context
    /// the table knows, until the guess's chance falls below [`MIN_CHANCE`].
    pub fn propose(&self, text: &[u32], max: usize) -> Vec<u32> {
        let mut seq = text.to_vec();
        let mut chance = 1.0;
        let mut out = Vec::new();
        while out.len() < max {
            let Some(&(id, share)) = (1..=self.order.min(seq.len()))
                .rev()
                .find_map(|n| self.next.get(&seq[seq.len() - n..]))
            else {
                break;
            };
            chance *= share;
            if chance < MIN_CHANCE {
                break;
            }
            out.push(id);
            seq.push(id);
        }
        out
    }

    /// Write the table as JSON (whole or not at all).
    pub fn save(&self, path: &Path) -> Result<()> {
        let stored = Stored {
            order: self.order,
            entries: self.entries.clone(),
        };
        let text = serde_json::to_vec(&stored)
            .map_err(|e| PlannerError::Invalid(format!("serialising the draft: {e}")))?;
        envs::files::write_atomic(path, &text).map_err(PlannerError::write(path))
    }

    /// The table [`SawDraft::save`] wrote, for a model of `vocab` tokens; a bad file, or one
    /// counted for a larger vocabulary (another tokenizer), is an error naming it.
    pub fn load(path: &Path, vocab: usize) -> Result<SawDraft> {
        let text = std::fs::read(path).map_err(PlannerError::io(path))?;
        let stored: Stored =
            serde_json::from_slice(&text).map_err(|e| PlannerError::data(path, e))?;
        if stored.order == 0 {
            return Err(PlannerError::data(path, "order 0"));
        }
        if let Some(e) = stored
            .entries
            .iter()
            .find(|e| e.context.is_empty() || e.context.len() > stored.order || e.count > e.total)
        {
            return Err(PlannerError::data(
                path,
                format!(
                    "the entry for context {:?} has {} tokens of context (order {}) and count \
                     {} of {}",
                    e.context,
                    e.context.len(),
                    stored.order,
                    e.count,
                    e.total
                ),
            ));
        }
        let outside = stored
            .entries
            .iter()
            .flat_map(|e| e.context.iter().chain([&e.next]))
            .find(|&&t| t as usize >= vocab);
        if let Some(t) = outside {
            return Err(PlannerError::data(
                path,
                format!(
                    "token {t} is outside the model's vocabulary of {vocab}: the table was \
                     counted for another tokenizer (build-saw-draft counts one for this \
                     checkpoint)"
                ),
            ));
        }
        Ok(SawDraft::from_entries(stored.order, stored.entries))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_guess_follows_the_longest_known_context_until_its_chance_falls() {
        // 1 2 3 4 three times, 1 2 3 5 once, 9 8 once: after [1 2] the table guesses 3 (4 of
        // 4), then 4 (3 of 4 after [1 2 3]), 0.75 in all, and nothing follows 4; [9] → 8 was
        // seen once, below the minimum count.
        let texts: Vec<Vec<u32>> = vec![
            vec![1, 2, 3, 4],
            vec![1, 2, 3, 4],
            vec![1, 2, 3, 4],
            vec![1, 2, 3, 5],
            vec![9, 8],
        ];
        let draft = SawDraft::count(texts.iter().map(Vec::as_slice));
        assert_eq!(draft.propose(&[1, 2], 8), vec![3, 4]);
        assert_eq!(draft.propose(&[1, 2], 1), vec![3]);
        assert_eq!(draft.propose(&[9], 8), Vec::<u32>::new());
    }

    #[test]
    fn an_unlikely_chain_stops_short() {
        // After 7: 8 twice, 6 twice, 5 once → 6 (the larger count, then the smaller id), share
        // 2/5; nothing follows 6.
        let texts: Vec<Vec<u32>> = vec![vec![7, 8], vec![7, 8], vec![7, 6], vec![7, 6], vec![7, 5]];
        let draft = SawDraft::count(texts.iter().map(Vec::as_slice));
        assert_eq!(draft.propose(&[7], 8), vec![6]);
        // After [1]: 2 three times and 3 three times → 2, share 0.5; [1 2] → 1 and [1 2 1] → 3,
        // share 1 each; [1 3] and [3] were seen once: the guess ends there.
        let texts: Vec<Vec<u32>> = vec![vec![1, 2, 1, 3], vec![1, 2, 1, 3], vec![1, 3, 1, 2]];
        let draft = SawDraft::count(texts.iter().map(Vec::as_slice));
        assert_eq!(draft.propose(&[1], 8), vec![2, 1, 3]);
        // Two guesses of share 0.5 in a row fall below the chance of 0.3: after [5] the table
        // guesses 6 (4 of 8, beside 9), and after [5 6] 7 (2 of 4, beside 8), 0.25 in all.
        let mut texts: Vec<Vec<u32>> =
            vec![vec![5, 6, 7], vec![5, 6, 7], vec![5, 6, 8], vec![5, 6, 8]];
        texts.extend(std::iter::repeat_n(vec![5, 9], 4));
        let draft = SawDraft::count(texts.iter().map(Vec::as_slice));
        assert_eq!(draft.propose(&[5], 8), vec![6]);
    }

    #[test]
    fn a_saved_table_loads_back_and_a_bad_one_names_its_file() {
        let texts: Vec<Vec<u32>> = vec![vec![1, 2, 3], vec![1, 2, 3]];
        let draft = SawDraft::count(texts.iter().map(Vec::as_slice));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FILE);
        draft.save(&path).unwrap();
        let back = SawDraft::load(&path, 4).unwrap();
        assert_eq!(back.entries, draft.entries);
        assert_eq!(back.propose(&[1], 8), vec![2, 3]);
        // Token 3 needs a vocabulary of at least 4.
        let e = SawDraft::load(&path, 3).unwrap_err().to_string();
        assert!(
            e.contains(FILE) && e.contains("token 3 is outside") && e.contains("of 3"),
            "{e}"
        );
        std::fs::write(
            &path,
            br#"{"order":2,"entries":[{"context":[],"next":1,"count":1,"total":1}]}"#,
        )
        .unwrap();
        let e = SawDraft::load(&path, 4).unwrap_err().to_string();
        assert!(e.contains(FILE) && e.contains("tokens of context"), "{e}");
    }
}
