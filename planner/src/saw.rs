//! The "I saw" text of a frame, from the simulator's ground truth (the paper's captions), in one
//! of two formats a checkpoint records, and the scores of a model's own "I saw" against it.
//!
//! - `plain`: the visible objects, largest first, with a coarse direction and distance
//!   (`a fridge on the left, near; a mug ahead, far`): what the earlier checkpoints read.
//! - `grounded`: also what each object rests on or is inside, and its state, so a planner can
//!   read where things are from it (`a mug in the sink basin, dirty, ahead, near; a fridge,
//!   closed, on the left, far`).

use std::collections::{BTreeMap, BTreeSet};

use envs::{Observation, WorldState};
use serde::{Deserialize, Serialize};

use crate::semantic::class_phrase;

/// Objects with fewer pixels than this are not mentioned.
const MIN_PIXELS: usize = 150;
/// At most this many objects are mentioned.
pub const MAX_OBJECTS: usize = 8;

/// Which "I saw" text a checkpoint was trained on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SawFormat {
    /// Class, direction, distance.
    #[default]
    Plain,
    /// Class, support, state, direction, distance.
    Grounded,
}

impl SawFormat {
    pub fn name(self) -> &'static str {
        match self {
            SawFormat::Plain => "plain",
            SawFormat::Grounded => "grounded",
        }
    }
}

/// Receptacles whose contents are "in" rather than "on" them.
const CONTAINERS: [&str; 12] = [
    "Sink",
    "SinkBasin",
    "Bathtub",
    "BathtubBasin",
    "GarbageCan",
    "Bowl",
    "Cup",
    "Mug",
    "Pot",
    "Pan",
    "Box",
    "LaundryHamper",
];

/// The ground-truth "I saw" of a frame. `state` gives supports and states (grounded only).
pub fn describe(obs: &Observation, state: &WorldState, format: SawFormat) -> String {
    let f = &obs.frame;
    // Per object instance: pixel count, column sum, depth sum.
    let mut stats: BTreeMap<u32, (usize, f64, f64)> = BTreeMap::new();
    for (i, (&inst, &d)) in f.instance.iter().zip(&f.depth_m).enumerate() {
        let is_object = obs
            .instances
            .get(inst as usize)
            .is_some_and(|x| x.object.is_some());
        if !is_object || !d.is_finite() {
            continue;
        }
        let e = stats.entry(inst).or_default();
        e.0 += 1;
        e.1 += (i % f.width) as f64;
        e.2 += f64::from(d);
    }
    let mut seen: Vec<(u32, usize, f64, f64)> = stats
        .into_iter()
        .filter(|(_, s)| s.0 >= MIN_PIXELS)
        .map(|(k, (n, col, depth))| (k, n, col / n as f64, depth / n as f64))
        .collect();
    seen.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let phrases: Vec<String> = seen
        .iter()
        .take(MAX_OBJECTS)
        .map(|&(k, _, col, depth)| {
            let instance = &obs.instances[k as usize];
            let third = f.width as f64 / 3.0;
            let side = if col < third {
                "on the left"
            } else if col > 2.0 * third {
                "on the right"
            } else {
                "ahead"
            };
            let range = if depth < 1.5 { "near" } else { "far" };
            let class = class_phrase(&instance.class);
            match format {
                SawFormat::Plain => format!("a {class} {side}, {range}"),
                SawFormat::Grounded => {
                    let object = instance.object.as_ref().and_then(|id| state.object(id));
                    let article = if class.starts_with(['a', 'e', 'i', 'o', 'u']) {
                        "an"
                    } else {
                        "a"
                    };
                    let mut text = format!("{article} {class}");
                    if let Some(parent) = object
                        .and_then(|o| o.parent_receptacles.first())
                        .and_then(|p| state.object(p))
                    {
                        let word = if parent.openable
                            || CONTAINERS.contains(&parent.object_type.as_str())
                        {
                            "in"
                        } else {
                            "on"
                        };
                        text.push_str(&format!(
                            " {word} the {}",
                            class_phrase(&parent.object_type)
                        ));
                    }
                    if let Some(o) = object {
                        for s in states(o, state) {
                            text.push_str(&format!(", {s}"));
                        }
                    }
                    format!("{text}, {side}, {range}")
                }
            }
        })
        .collect();
    if phrases.is_empty() {
        "nothing close".to_string()
    } else {
        phrases.join("; ")
    }
}

/// The state words of an object: open or closed, turned on or off, dirty or clean, hot, cold.
fn states(o: &envs::ObjectState, world: &WorldState) -> Vec<&'static str> {
    let mut out = Vec::new();
    if o.openable {
        out.push(if o.is_open { "open" } else { "closed" });
    }
    if o.toggleable {
        out.push(if o.is_toggled {
            "turned on"
        } else {
            "turned off"
        });
    }
    if o.is_dirty {
        out.push("dirty");
    } else if world.cleaned.contains(&o.id) {
        out.push("clean");
    }
    if world.heated.contains(&o.id) {
        out.push("hot");
    }
    if world.cooled.contains(&o.id) {
        out.push("cold");
    }
    out
}

/// One object an "I saw" text mentions.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct SawItem {
    pub class: String,
    /// What it is on or in (grounded texts).
    pub support: Option<String>,
}

/// Reads "I saw" texts back into objects, by the phrases of the known classes.
pub struct SawReader {
    /// Class phrases, longest first, so `butter knife` wins over `knife`.
    phrases: Vec<String>,
}

impl SawReader {
    pub fn new<'a>(classes: impl IntoIterator<Item = &'a str>) -> SawReader {
        let mut phrases: Vec<String> = classes.into_iter().map(class_phrase).collect();
        phrases.sort_by(|a, b| b.len().cmp(&a.len()).then(a.cmp(b)));
        phrases.dedup();
        SawReader { phrases }
    }

    /// The longest known class phrase at the start of `text`, and the rest.
    fn class_at<'t>(&self, text: &'t str) -> Option<(&str, &'t str)> {
        self.phrases.iter().find_map(|p| {
            let rest = text.strip_prefix(p.as_str())?;
            (rest.is_empty() || rest.starts_with([' ', ','])).then_some((p.as_str(), rest))
        })
    }

    /// The objects of a text; items that name no known class are skipped.
    pub fn items(&self, text: &str) -> Vec<SawItem> {
        text.split(';')
            .filter_map(|item| {
                let item = item.trim().trim_end_matches('.').trim();
                let item = item
                    .strip_prefix("a ")
                    .or_else(|| item.strip_prefix("an "))
                    .unwrap_or(item);
                let (class, rest) = self.class_at(item)?;
                let rest = rest.trim_start();
                let support = rest
                    .strip_prefix("in the ")
                    .or_else(|| rest.strip_prefix("on the "))
                    .and_then(|r| self.class_at(r))
                    .filter(|(_, after)| after.is_empty() || after.starts_with(','))
                    .map(|(p, _)| p.to_string());
                Some(SawItem {
                    class: class.to_string(),
                    support,
                })
            })
            .collect()
    }
}

/// How a model's own "I saw" compares with the ground truth over a set of frames: objects as
/// sets of classes per frame (micro-averaged), supports over the objects both name.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SawScores {
    pub frames: usize,
    pub object_precision: f64,
    pub object_recall: f64,
    /// Of the objects both texts name where the truth gives a support, the share whose
    /// support the model names the same (`None` when the truth names no supports: plain).
    pub support_accuracy: Option<f64>,
    /// Frames whose objects (and supports) the model lists exactly as the truth, in order.
    pub exact: f64,
}

impl SawScores {
    pub fn of(reader: &SawReader, pairs: &[(String, String)]) -> SawScores {
        let (mut hit, mut predicted, mut truth) = (0usize, 0usize, 0usize);
        let (mut support_hit, mut support_total, mut exact) = (0usize, 0usize, 0usize);
        for (model, gt) in pairs {
            let m = reader.items(model);
            let g = reader.items(gt);
            exact += usize::from(m == g);
            let mc: BTreeSet<&str> = m.iter().map(|i| i.class.as_str()).collect();
            let gc: BTreeSet<&str> = g.iter().map(|i| i.class.as_str()).collect();
            hit += mc.intersection(&gc).count();
            predicted += mc.len();
            truth += gc.len();
            for gi in g.iter().filter(|i| i.support.is_some()) {
                if mc.contains(gi.class.as_str()) {
                    support_total += 1;
                    support_hit += usize::from(
                        m.iter()
                            .any(|mi| mi.class == gi.class && mi.support == gi.support),
                    );
                }
            }
        }
        let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
        SawScores {
            frames: pairs.len(),
            object_precision: ratio(hit, predicted),
            object_recall: ratio(hit, truth),
            support_accuracy: (support_total > 0).then(|| ratio(support_hit, support_total)),
            exact: ratio(exact, pairs.len()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reader() -> SawReader {
        SawReader::new([
            "Knife",
            "ButterKnife",
            "SinkBasin",
            "Mug",
            "Fridge",
            "CounterTop",
        ])
    }

    #[test]
    fn texts_read_back_into_classes_and_supports() {
        let items = reader().items(
            "a mug in the sink basin, dirty, ahead, near; a fridge, closed, on the left, far; \
             a butter knife on the counter top, on the right, near",
        );
        assert_eq!(
            items,
            [
                SawItem {
                    class: "mug".into(),
                    support: Some("sink basin".into())
                },
                SawItem {
                    class: "fridge".into(),
                    support: None
                },
                SawItem {
                    class: "butter knife".into(),
                    support: Some("counter top".into())
                },
            ]
        );
        // The plain format: "on the left" is a direction, not a support.
        let plain = reader().items("a fridge on the left, near; a zebra ahead, far");
        assert_eq!(
            plain,
            [SawItem {
                class: "fridge".into(),
                support: None
            }]
        );
    }

    #[test]
    fn scores_count_objects_and_supports_as_worked_out_by_hand() {
        let truth = "a mug in the sink basin, ahead, near; a fridge, closed, on the left, far; \
                     a knife on the counter top, on the right, near";
        // Right: mug (wrong support), fridge. Missed: knife. Extra: butter knife.
        let model = "a mug on the counter top, ahead, near; a fridge, closed, on the left, far; \
                     a butter knife on the counter top, on the right, near";
        let s = SawScores::of(&reader(), &[(model.into(), truth.into())]);
        assert_eq!(s.frames, 1);
        assert!((s.object_precision - 2.0 / 3.0).abs() < 1e-12);
        assert!((s.object_recall - 2.0 / 3.0).abs() < 1e-12);
        // Supports: the truth gives two (mug, knife); the model names the mug only, wrongly.
        assert_eq!(s.support_accuracy, Some(0.0));
        assert_eq!(s.exact, 0.0);
        let same = SawScores::of(&reader(), &[(truth.into(), truth.into())]);
        assert_eq!(
            (
                same.object_precision,
                same.object_recall,
                same.support_accuracy,
                same.exact
            ),
            (1.0, 1.0, Some(1.0), 1.0)
        );
    }
}
