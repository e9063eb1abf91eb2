//! The mixture a training batch draws from: frame pairs, the expert's plan sequences and the
//! loop's own queries, some plans without their 3D tokens (the text-only ablation), each slot
//! a deterministic function of the step so that a resumed run draws the same batches.

use super::{PlanningPair, FRAME_PAIR, LOOP_PAIR};
use crate::train::{Example, Stage};

/// Share of planning pairs whose 3D tokens are dropped, so one checkpoint also serves the
/// text-only ablation.
pub const TEXT_ONLY_PERCENT: u64 = 20;
/// Share of planning slots given to the loop's own queries (when there are any).
pub const LOOP_SHARE_PERCENT: u64 = 30;

/// One trajectory in this many is held out of every batch: its pairs give the validation loss.
pub const HELD_OUT_EVERY: u64 = 50;

/// Whether `task` (a trajectory's path) is held out of training (FNV-1a of its name: the same
/// split on every run and machine).
pub fn held_out(task: &str) -> bool {
    fnv1a(task).is_multiple_of(HELD_OUT_EVERY)
}

fn fnv1a(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// What a batch draws from.
pub struct Pools<'a> {
    pub plan: Vec<&'a PlanningPair>,
    pub frame: Vec<&'a PlanningPair>,
    pub looped: Vec<&'a PlanningPair>,
    pub features: &'a [Vec<f32>],
    pub goals: &'a [Vec<f32>],
    /// Percent of a stage-2 batch's slots given to frame pairs.
    pub frame_share_percent: u64,
}

impl<'a> Pools<'a> {
    /// `pairs` sorted into their pools by task type, those of held-out trajectories
    /// ([`held_out`]) left out.
    pub fn new(
        pairs: &'a [PlanningPair],
        features: &'a [Vec<f32>],
        goals: &'a [Vec<f32>],
        frame_share_percent: u64,
    ) -> Pools<'a> {
        let (frame, rest): (Vec<&PlanningPair>, Vec<&PlanningPair>) = pairs
            .iter()
            .filter(|p| !held_out(&p.task))
            .partition(|p| p.task_type == FRAME_PAIR);
        let (looped, plan) = rest.into_iter().partition(|p| p.task_type == LOOP_PAIR);
        Pools {
            plan,
            frame,
            looped,
            features,
            goals,
            frame_share_percent,
        }
    }

    /// The validation examples: of the held-out trajectories' pairs, up to `plans` planning
    /// pairs (the expert's and the loop's, in file order) and up to `frames` frame pairs, each
    /// with its 3D tokens.
    pub fn validation(
        pairs: &[PlanningPair],
        features: &[Vec<f32>],
        goals: &[Vec<f32>],
        plans: usize,
        frames: usize,
    ) -> Vec<Example> {
        let held: Vec<&PlanningPair> = pairs.iter().filter(|p| held_out(&p.task)).collect();
        let (frame, plan): (Vec<&PlanningPair>, Vec<&PlanningPair>) =
            held.into_iter().partition(|p| p.task_type == FRAME_PAIR);
        plan.into_iter()
            .take(plans)
            .chain(frame.into_iter().take(frames))
            .map(|p| example(p, features, goals, false))
            .collect()
    }

    /// A deterministic pseudo-random example per (step, slot): a resumed run draws the same
    /// ones. The pools it may draw from must not be empty (stage 1 draws frames only).
    pub fn sample(&self, step: usize, slot: usize, seed: u64, stage: Stage) -> Example {
        let h = (step as u64 * 1_000_003 + slot as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ seed;
        let h2 = h.rotate_left(29).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        let frame = stage == Stage::One || h2 % 100 < self.frame_share_percent;
        let from_loop =
            !frame && !self.looped.is_empty() && (h2 / 10_000) % 100 < LOOP_SHARE_PERCENT;
        let pool = if frame {
            &self.frame
        } else if from_loop {
            &self.looped
        } else {
            &self.plan
        };
        let p = pool[(h % pool.len() as u64) as usize];
        let drop = !frame && (h2 / 100) % 100 < TEXT_ONLY_PERCENT;
        example(p, self.features, self.goals, drop)
    }
}

/// The example of pair `p` (without its 3D tokens when `drop`).
fn example(p: &PlanningPair, features: &[Vec<f32>], goals: &[Vec<f32>], drop: bool) -> Example {
    Example {
        features: match p.features {
            Some(i) if !drop => features[i].clone(),
            _ => Vec::new(),
        },
        goal: p
            .goal
            .and_then(|i| goals.get(i))
            .cloned()
            .unwrap_or_default(),
        prompt: p.prompt.clone(),
        answer: p.answer.clone(),
        follow: p.follow.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(task_type: &str, i: usize) -> PlanningPair {
        PlanningPair {
            task: format!("{task_type}-{i}"),
            repeat_idx: 0,
            task_type: task_type.to_string(),
            prompt: format!("prompt {task_type} {i}"),
            answer: "Stop.".into(),
            follow: Vec::new(),
            features: Some(i),
            goal: None,
        }
    }

    #[test]
    fn batches_mix_the_pools_in_their_shares_and_repeat_on_resume() {
        let mut pairs: Vec<PlanningPair> =
            (0..10).map(|i| pair("pick_and_place_simple", i)).collect();
        pairs.extend((10..20).map(|i| pair(FRAME_PAIR, i)));
        pairs.extend((20..30).map(|i| pair(LOOP_PAIR, i)));
        let features: Vec<Vec<f32>> = (0..30).map(|i| vec![i as f32]).collect();
        let pools = Pools::new(&pairs, &features, &[], 15);
        let kept =
            |range: std::ops::Range<usize>| range.filter(|&i| !held_out(&pairs[i].task)).count();
        assert_eq!(
            (pools.plan.len(), pools.frame.len(), pools.looped.len()),
            (kept(0..10), kept(10..20), kept(20..30))
        );
        let (mut frames, mut loops, mut plans, mut dropped) = (0, 0, 0, 0);
        let n = 20_000;
        for step in 0..n / 8 {
            for slot in 0..8 {
                let e = pools.sample(step, slot, 7, Stage::Two);
                assert_eq!(
                    e,
                    pools.sample(step, slot, 7, Stage::Two),
                    "not deterministic"
                );
                match e.prompt.split(' ').nth(1) {
                    Some(FRAME_PAIR) => frames += 1,
                    Some(LOOP_PAIR) => loops += 1,
                    _ => plans += 1,
                }
                dropped += usize::from(e.features.is_empty());
            }
        }
        let share = |k: usize| 100.0 * k as f64 / n as f64;
        // Frames 15%; of the rest, 30% loop queries and 70% plans; 20% of those lose their tokens.
        assert!(
            (share(frames) - 15.0).abs() < 1.5,
            "frames {}",
            share(frames)
        );
        assert!(
            (share(loops) - 0.85 * 30.0).abs() < 1.5,
            "loops {}",
            share(loops)
        );
        assert!(
            (share(plans) - 0.85 * 70.0).abs() < 1.5,
            "plans {}",
            share(plans)
        );
        assert!(
            (share(dropped) - 0.85 * 20.0).abs() < 1.5,
            "dropped {}",
            share(dropped)
        );
        // Stage 1 draws frames only, with their tokens.
        for slot in 0..50 {
            let e = pools.sample(3, slot, 7, Stage::One);
            assert!(e.prompt.contains(FRAME_PAIR) && !e.features.is_empty());
        }
    }

    #[test]
    fn held_out_trajectories_never_reach_a_batch_and_give_the_validation() {
        // FNV-1a's published values.
        assert_eq!(fnv1a(""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a("a"), 0xaf63_dc4c_8601_ec8c);
        let mut pairs: Vec<PlanningPair> =
            (0..1000).map(|i| pair("pick_heat_then_place", i)).collect();
        pairs.extend((1000..2000).map(|i| pair(FRAME_PAIR, i)));
        let features: Vec<Vec<f32>> = (0..2000).map(|i| vec![i as f32]).collect();
        let held = pairs.iter().filter(|p| held_out(&p.task)).count();
        // One in 50 of 2,000 names: 40 expected.
        assert!((20..=60).contains(&held), "{held} held out");
        let pools = Pools::new(&pairs, &features, &[], 15);
        assert_eq!(pools.plan.len() + pools.frame.len(), 2000 - held);
        for step in 0..500 {
            for slot in 0..8 {
                let e = pools.sample(step, slot, 3, Stage::Two);
                let i: usize = e.prompt.rsplit(' ').next().unwrap().parse().unwrap();
                assert!(!held_out(&pairs[i].task), "{} was drawn", pairs[i].task);
            }
        }
        let valid = Pools::validation(&pairs, &features, &[], 5, 3);
        assert_eq!(valid.len(), 8);
        assert!(valid[..5].iter().all(|e| !e.prompt.contains(FRAME_PAIR)));
        assert!(valid[5..].iter().all(|e| e.prompt.contains(FRAME_PAIR)));
        for e in &valid {
            assert!(held_out(&pairs[e.features[0] as usize].task));
        }
    }
}
