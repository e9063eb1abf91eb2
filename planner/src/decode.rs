//! Grammar-constrained decoding: the model can only emit a valid step, `Action Object
//! [Receptacle]` in LLM-Planner's vocabulary with ALFRED's classes, or `Stop`. Every valid step
//! is tokenised once into a trie; at each position only the trie's children may be chosen.

use std::collections::BTreeMap;

use envs::alfred::StepAction;

use crate::error::{PlannerError, Result};

/// Every valid step as text: Navigation / interactions with each object class, Put with each
/// receptacle class, and `Stop`.
pub fn valid_steps(objects: &[String], receptacles: &[String]) -> Vec<String> {
    let mut steps = vec!["Stop".to_string()];
    for action in StepAction::ALL {
        for o in objects {
            let o = o.to_lowercase();
            if action == StepAction::PutObject {
                steps.extend(
                    receptacles
                        .iter()
                        .map(|r| format!("{action} {o} {}", r.to_lowercase())),
                );
            } else {
                steps.push(format!("{action} {o}"));
            }
        }
    }
    steps
}

#[derive(Clone, Debug, Default)]
struct Node {
    children: BTreeMap<u32, usize>,
    /// The step this node completes, if a step ends here.
    step: Option<usize>,
}

/// A trie over the token sequences of the valid steps.
#[derive(Clone, Debug)]
pub struct StepGrammar {
    steps: Vec<String>,
    nodes: Vec<Node>,
    /// Each step's trie nodes, root excluded, in order.
    paths: Vec<Vec<usize>>,
    /// Token that closes a step (end of sequence or newline); always offered once a step is
    /// complete.
    end: u32,
}

impl StepGrammar {
    pub fn new(
        steps: Vec<String>,
        end: u32,
        tokenize: impl Fn(&str) -> Result<Vec<u32>>,
    ) -> Result<StepGrammar> {
        let mut nodes = vec![Node::default()];
        let mut paths = Vec::with_capacity(steps.len());
        for (i, step) in steps.iter().enumerate() {
            let mut at = 0;
            let mut path = Vec::new();
            for t in tokenize(step)? {
                let next = nodes.len();
                at = *nodes[at].children.entry(t).or_insert(next);
                if at == next {
                    nodes.push(Node::default());
                }
                path.push(at);
            }
            paths.push(path);
            if let Some(j) = nodes[at].step {
                return Err(PlannerError::Tokenizer {
                    path: "<step grammar>".into(),
                    message: format!(
                        "{:?} and {:?} tokenise alike: decoding could not tell them apart",
                        steps[j], step
                    ),
                });
            }
            nodes[at].step = Some(i);
        }
        Ok(StepGrammar {
            steps,
            nodes,
            paths,
            end,
        })
    }

    /// The trie nodes that lead to at least one step `allow` accepts (the root always): decoding
    /// within it can only end on such a step.
    pub fn mask(&self, allow: impl Fn(&str) -> bool) -> StepMask {
        let mut open = vec![false; self.nodes.len()];
        let mut ends = vec![false; self.nodes.len()];
        open[0] = true;
        for (step, path) in self.steps.iter().zip(&self.paths) {
            if !allow(step) {
                continue;
            }
            for &n in path {
                open[n] = true;
            }
            if let Some(&last) = path.last() {
                ends[last] = true;
            }
        }
        StepMask { open, ends }
    }

    pub fn steps(&self) -> &[String] {
        &self.steps
    }

    /// The steps decoding within `mask` may end on (all of them without one).
    pub fn kept<'a>(&'a self, mask: Option<&'a StepMask>) -> impl Iterator<Item = &'a str> + 'a {
        self.steps
            .iter()
            .zip(&self.paths)
            .filter(move |(_, path)| mask.is_none_or(|m| path.last().is_some_and(|&n| m.ends[n])))
            .map(|(s, _)| s.as_str())
    }

    /// The tokens allowed after the partial step at trie node `node` (the root, `0`, is an
    /// empty step), each with the node it leads to: `None` for the end token, offered where a
    /// step is complete. Within `mask`, only those that lead to a step it keeps.
    pub fn next_tokens(&self, node: usize, mask: Option<&StepMask>) -> Vec<(u32, Option<usize>)> {
        let Some(n) = self.nodes.get(node) else {
            return Vec::new();
        };
        let mut out: Vec<(u32, Option<usize>)> = n
            .children
            .iter()
            .filter(|(_, &c)| mask.is_none_or(|m| m.open[c]))
            .map(|(&t, &c)| (t, Some(c)))
            .collect();
        if n.step.is_some() && mask.is_none_or(|m| m.ends[node]) {
            out.push((self.end, None));
        }
        out
    }

    /// The step trie node `node` completes, if any.
    pub fn step_at(&self, node: usize) -> Option<&str> {
        self.nodes.get(node)?.step.map(|i| self.steps[i].as_str())
    }

    /// Greedy decoding under the grammar (and within `mask`, if given). `next_logits(tokens so
    /// far)` gives the scores of the next token; returns the chosen step's text and its tokens.
    pub fn decode(
        &self,
        mask: Option<&StepMask>,
        mut next_logits: impl FnMut(&[u32]) -> Result<Vec<f32>>,
    ) -> Result<(String, Vec<u32>)> {
        let mut at = 0;
        let mut tokens = Vec::new();
        loop {
            let allowed = self.next_tokens(at, mask);
            let logits = next_logits(&tokens)?;
            let best = allowed
                .iter()
                .copied()
                .max_by(|a, b| {
                    let s = |t: u32| logits.get(t as usize).copied().unwrap_or(f32::NEG_INFINITY);
                    s(a.0).total_cmp(&s(b.0)).then(b.0.cmp(&a.0))
                })
                .unwrap_or((self.end, None));
            match best {
                (_, Some(next)) => {
                    tokens.push(best.0);
                    at = next;
                }
                // Only reachable at a complete step: every open trie leaf is a kept step, and
                // `Stop` is one every mask the filters build keeps.
                (_, None) => {
                    let step = self.nodes[at].step.unwrap_or(0);
                    return Ok((self.steps[step].clone(), tokens));
                }
            }
        }
    }
}

/// The part of a [`StepGrammar`] some steps span ([`StepGrammar::mask`]).
#[derive(Clone, Debug, PartialEq)]
pub struct StepMask {
    /// Node on the way to a kept step.
    open: Vec<bool>,
    /// Node that completes a kept step.
    ends: Vec<bool>,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A word-level tokenizer over a fixed vocabulary (ids from 1; 0 is the end token).
    fn words<'a>(vocab: &'a [&'a str]) -> impl Fn(&str) -> Result<Vec<u32>> + 'a {
        move |s: &str| {
            Ok(s.split(' ')
                .map(|w| {
                    vocab
                        .iter()
                        .position(|v| *v == w)
                        .map_or(999, |i| i as u32 + 1)
                })
                .collect())
        }
    }

    #[test]
    fn any_scores_decode_to_a_valid_step() {
        let objects = vec!["Apple".to_string(), "Mug".to_string()];
        let receptacles = vec!["Fridge".to_string(), "Sink".to_string()];
        let steps = valid_steps(&objects, &receptacles);
        assert_eq!(steps.len(), 1 + 7 * 2 + 2 * 2);
        let mut vocab: Vec<&str> = vec!["Stop"];
        vocab.extend(StepAction::ALL.map(StepAction::name));
        vocab.extend(["apple", "mug", "fridge", "sink"]);
        let grammar = StepGrammar::new(steps.clone(), 0, words(&vocab)).unwrap();
        // Pseudo-random scores over a vocabulary larger than the grammar's, many times.
        let mut seed = 7u64;
        for _ in 0..500 {
            let (step, _) = grammar
                .decode(None, |_| {
                    Ok((0..40)
                        .map(|_| {
                            seed = seed
                                .wrapping_mul(6364136223846793005)
                                .wrapping_add(1442695040888963407);
                            (seed >> 40) as f32
                        })
                        .collect())
                })
                .unwrap();
            assert!(steps.contains(&step), "{step}");
        }
        // Scores that favour PutObject apple fridge are followed.
        let want = words(&vocab)("PutObject apple fridge").unwrap();
        let (step, tokens) = grammar
            .decode(None, |so_far| {
                let mut l = vec![0.0; 40];
                if let Some(&t) = want.get(so_far.len()) {
                    l[t as usize] = 5.0;
                } else {
                    l[0] = 5.0;
                }
                Ok(l)
            })
            .unwrap();
        assert_eq!(step, "PutObject apple fridge");
        assert_eq!(tokens, want);
    }

    /// Within a mask, the same scores that favour a step it drops decode to the best step it
    /// keeps, and the beam's view of the trie offers only the kept branches.
    #[test]
    fn kept_lists_the_steps_a_mask_allows_and_every_step_without_one() {
        let objects = vec!["Apple".to_string(), "Mug".to_string()];
        let receptacles = vec!["Fridge".to_string(), "Sink".to_string()];
        let mut vocab: Vec<&str> = vec!["Stop"];
        vocab.extend(StepAction::ALL.map(StepAction::name));
        vocab.extend(["apple", "mug", "fridge", "sink"]);
        let steps = valid_steps(&objects, &receptacles);
        let grammar = StepGrammar::new(steps.clone(), 0, words(&vocab)).unwrap();
        let mask = grammar.mask(|s| s.starts_with("PickupObject") || s == "Stop");
        let kept: Vec<&str> = grammar.kept(Some(&mask)).collect();
        assert_eq!(kept, ["Stop", "PickupObject apple", "PickupObject mug"]);
        assert_eq!(grammar.kept(None).count(), steps.len());
    }

    #[test]
    fn a_mask_keeps_decoding_to_the_steps_it_allows() {
        let objects = vec!["Apple".to_string(), "Mug".to_string()];
        let receptacles = vec!["Fridge".to_string(), "Sink".to_string()];
        let mut vocab: Vec<&str> = vec!["Stop"];
        vocab.extend(StepAction::ALL.map(StepAction::name));
        vocab.extend(["apple", "mug", "fridge", "sink"]);
        let tok = words(&vocab);
        let grammar =
            StepGrammar::new(valid_steps(&objects, &receptacles), 0, words(&vocab)).unwrap();
        let mask = grammar.mask(|s| !s.contains("fridge") && s != "PickupObject apple");
        // Scores: PutObject apple fridge best, then PutObject apple sink.
        let best = tok("PutObject apple fridge").unwrap();
        let second = tok("PutObject apple sink").unwrap();
        let logits = |so_far: &[u32]| -> Result<Vec<f32>> {
            let mut l = vec![0.0; 40];
            match (best.get(so_far.len()), second.get(so_far.len())) {
                (Some(&b), Some(&s)) => {
                    l[b as usize] = 5.0;
                    l[s as usize] = 4.0;
                }
                _ => l[0] = 5.0,
            }
            Ok(l)
        };
        assert_eq!(
            grammar.decode(None, logits).unwrap().0,
            "PutObject apple fridge"
        );
        assert_eq!(
            grammar.decode(Some(&mask), logits).unwrap().0,
            "PutObject apple sink"
        );
        // After "PickupObject", only mug continues; "PickupObject apple" cannot end.
        let pickup = tok("PickupObject").unwrap()[0];
        let at = grammar
            .next_tokens(0, Some(&mask))
            .into_iter()
            .find(|(t, _)| *t == pickup)
            .and_then(|(_, n)| n)
            .unwrap();
        let offered: Vec<u32> = grammar
            .next_tokens(at, Some(&mask))
            .iter()
            .map(|(t, _)| *t)
            .collect();
        assert_eq!(offered, tok("mug").unwrap());
        assert_eq!(grammar.next_tokens(at, None).len(), 2);
    }
}
