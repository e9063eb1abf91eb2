//! Whole static plans: the most probable plan a beam search finds under the step grammar, one
//! KV cache per beam for its whole plan, and a plan's log-probability by teacher forcing.

use super::{Query, SceneLlm};
use crate::decode::StepMask;
use crate::error::Result;
use crate::model::Cache;
use crate::vocab;

/// Longest plan a static query builds.
pub const MAX_PLAN_STEPS: usize = 40;

impl SceneLlm {
    /// The most probable whole plan `width` beams find for `query` (from no step done),
    /// searched token by token under the step grammar and the goal's reading, with its
    /// log-probability. The query for each step extends the previous one by its answer, so each
    /// beam keeps one KV cache for its whole plan (the same logits as asking
    /// [`SceneLlm::next_step`] each time); the `. Next-step:` between steps is given, not
    /// scored. With one beam this is greedy decoding.
    pub fn static_plan(&self, query: &Query<'_>, width: usize) -> Result<(Vec<String>, f64)> {
        let (cache, pos, log_probs, between) = self.plan_start(query)?;
        let mask = self.goal_mask(query.goal, query.seen)?;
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
            beams = self.extend(&beams, mask.as_deref(), width, &between)?;
        }
        Ok(beams
            .into_iter()
            .next()
            .map(|b| (b.done, b.score))
            .unwrap_or_default())
    }

    /// The `width` best one-token extensions of the live beams; finished beams compete as
    /// they are.
    fn extend(
        &self,
        beams: &[Beam],
        mask: Option<&StepMask>,
        width: usize,
        between: &[u32],
    ) -> Result<Vec<Beam>> {
        let mut options: Vec<(f64, usize, Option<Extension>)> = Vec::new();
        for (i, b) in beams.iter().enumerate() {
            if b.finished {
                options.push((b.score, i, None));
                continue;
            }
            for (t, next) in self.grammar.next_tokens(b.node, mask) {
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
                    b.log_probs =
                        log_softmax(&self.next_logits_ids(&[token], b.pos, &mut b.cache)?);
                    b.pos += 1;
                    b.node = node;
                }
                None => self.close_step(&mut b, between)?,
            }
            next_beams.push(b);
        }
        Ok(next_beams)
    }

    /// A beam's step is spelled: `Stop` (or the longest plan) finishes it, any other step is
    /// done and the tokens between steps are fed.
    fn close_step(&self, b: &mut Beam, between: &[u32]) -> Result<()> {
        let step = self.grammar.step_at(b.node).unwrap_or("Stop").to_string();
        b.node = 0;
        if step == "Stop" {
            b.finished = true;
            return Ok(());
        }
        b.done.push(step);
        if b.done.len() >= MAX_PLAN_STEPS {
            b.finished = true;
        } else {
            b.log_probs = log_softmax(&self.next_logits_ids(between, b.pos, &mut b.cache)?);
            b.pos += between.len();
        }
        Ok(())
    }

    /// A static plan's start: the cache after the planning query, its length, the first
    /// step's token log-probabilities, and the tokens given between steps (`. Next-step:`).
    fn plan_start(&self, query: &Query<'_>) -> Result<(Cache, usize, Vec<f32>, Vec<u32>)> {
        let mut cache = Cache::default();
        let (fed, logits) = self.planning_start(query, &[], &mut cache)?;
        Ok((cache, fed, log_softmax(&logits), self.between_steps()?))
    }

    /// The log-probability the model gives `plan` followed by `Stop` (the sum over every step's
    /// tokens and closing token; the `. Next-step:` between steps is given), by teacher forcing.
    pub fn plan_log_prob(&self, query: &Query<'_>, plan: &[String]) -> Result<f64> {
        let (mut cache, mut pos, mut log_probs, between) = self.plan_start(query)?;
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
            for t in vocab::encode(self.model.tokenizer(), &self.words.speak(step))? {
                total += lp(&log_probs, t);
                log_probs = log_softmax(&self.next_logits_ids(&[t], pos, &mut cache)?);
                pos += 1;
            }
            total += lp(&log_probs, self.step_end);
            if i < plan.len() {
                log_probs = log_softmax(&self.next_logits_ids(&between, pos, &mut cache)?);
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
