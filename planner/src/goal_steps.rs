//! Which steps a goal's parse allows: decoding keeps the plan on the objects the parser read.
//!
//! Why: the planning prompt holds the parser's sentence, and a static plan follows it, but the
//! loop asks again at every step with a fresh "I saw" and a grown memory, and there the decoder
//! drifts: with a right parse, executed plans named another object or destination — a pot for
//! the pan, bread for the second knife, the dining table for the side table, a tomato heated
//! for a cold one (BENCHMARKS.md, "Goal-consistent decoding"). A head constrains only where it is sure: a parse the parser doubts leaves
//! the decoder free to overrule it, as it rightly does in some episodes.
//!
//! The rules follow ALFRED's seven task types (`docs/alfred.md`): the hand only holds
//! the task's object, its sliced pieces, the knife that slices it and the movable receptacle;
//! the object goes only into its destination, the movable receptacle, or the appliance its type
//! passes through (sink, microwave, fridge); the movable receptacle goes only into the
//! destination; only the lamp (look_at), the microwave (heat) or the faucet (clean) is turned on
//! or off, and a lamp is walked to only to be turned on. Other Navigation, opening, closing and
//! `Stop` stay free: finding things is the scene's business, not the goal's.

use std::collections::BTreeSet;

use envs::alfred::{PlanStep, StepAction};

use crate::goal_parse::ReadGoal;

/// A head at least this sure constrains the steps (the parser's probability of its label).
pub const MIN_CONFIDENCE: f32 = 0.5;

const LAMPS: [&str; 2] = ["desklamp", "floorlamp"];

/// The checks one goal's parse puts on steps (class names lower-case, as steps speak them).
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct StepFilter {
    /// What the hand may pick up or put down; `None`: anything.
    held: Option<Vec<String>>,
    /// What may be sliced; `None`: anything.
    sliced: Option<Vec<String>>,
    /// Where the object (or its slices) may go; `None`: anywhere.
    object_into: Option<Vec<String>>,
    /// The movable receptacles and where they may go.
    movable_into: Option<(Vec<String>, Vec<String>)>,
    /// What may be toggled; `None`: anything.
    toggled: Option<Vec<String>>,
    /// Objects put down anywhere (the knife after slicing).
    free: Vec<String>,
}

fn same(a: &str, b: &str) -> bool {
    let base = |s: &str| {
        match s {
            "sinkbasin" => "sink",
            "bathtubbasin" => "bathtub",
            other => other,
        }
        .to_string()
    };
    base(a) == base(b)
}

fn any_of(list: &[String], x: &str) -> bool {
    list.iter().any(|l| same(l, x))
}

/// A label the parser gives at least this probability may stand in for its choice when the
/// scene shows it and not the choice (a ladle where the goal says spoon and no spoon was seen).
pub const SCENE_ALTERNATIVE: f32 = 0.1;

/// Whether `seen` (THOR class names) holds `class`, sink and basin alike.
fn seen_has(seen: &BTreeSet<String>, class: &str) -> bool {
    seen.iter()
        .any(|s| same(&s.to_lowercase(), &class.to_lowercase()))
}

impl StepFilter {
    /// The checks of `read` where its heads are at least `min_confidence` sure.
    pub fn new(read: &ReadGoal, min_confidence: f32) -> StepFilter {
        StepFilter::in_scene(read, min_confidence, &BTreeSet::new())
    }

    /// [`StepFilter::new`], reading the scene too: where the classes seen so far (`seen`) do
    /// not hold a head's choice but do hold another label the parser gives at least
    /// [`SCENE_ALTERNATIVE`], that label is allowed as well, and the decoder, which reads the
    /// scene, chooses between them.
    pub fn in_scene(read: &ReadGoal, min_confidence: f32, seen: &BTreeSet<String>) -> StepFilter {
        let p = &read.parse;
        let [task_sure, object_sure, sliced_sure, dest_sure, movable_sure] =
            read.confidence.map(|c| c >= min_confidence);
        let labels = |k: usize, chosen: &str| -> Vec<String> {
            let mut out = vec![chosen.to_lowercase()];
            if chosen.is_empty() || seen_has(seen, chosen) {
                return out;
            }
            if let Some(alts) = read.alternatives.get(k) {
                out.extend(
                    alts.iter()
                        .filter(|(l, q)| {
                            *q >= SCENE_ALTERNATIVE && !l.is_empty() && seen_has(seen, l)
                        })
                        .map(|(l, _)| l.to_lowercase()),
                );
            }
            out
        };
        let objects = labels(1, &p.object);
        let dests = labels(3, &p.destination);
        let movables: Vec<String> = labels(4, &p.movable)
            .into_iter()
            .filter(|m| !m.is_empty())
            .collect();
        let task = p.task_type.as_str();
        let knives = ["knife", "butterknife"].map(String::from);
        // Where the parse doubts slicing, both forms and the knives stay possible.
        let slicing = !sliced_sure || p.sliced;
        let held = (object_sure && task_sure && movable_sure && !p.object.is_empty()).then(|| {
            let mut h = objects.clone();
            if slicing {
                h.extend(objects.iter().map(|o| format!("{o}sliced")));
                h.extend(knives.iter().cloned());
            }
            h.extend(movables.iter().cloned());
            h
        });
        let sliced = if sliced_sure && !p.sliced {
            Some(Vec::new())
        } else {
            object_sure.then(|| objects.clone())
        };
        let object_into = (task_sure && dest_sure && movable_sure && !p.destination.is_empty())
            .then(|| {
                let mut into = dests.clone();
                match task {
                    "pick_clean_then_place_in_recep" => {
                        into.extend(["sink", "bathtub"].map(String::from));
                    }
                    "pick_heat_then_place_in_recep" => into.push("microwave".into()),
                    "pick_cool_then_place_in_recep" => into.push("fridge".into()),
                    _ => {}
                }
                into.extend(movables.iter().cloned());
                into
            });
        let movable_into =
            (dest_sure && movable_sure && !movables.is_empty() && !dests[0].is_empty())
                .then(|| (movables.clone(), dests.clone()));
        let toggled = task_sure.then(|| match task {
            "look_at_obj_in_light" if dest_sure && !p.destination.is_empty() => dests.clone(),
            "look_at_obj_in_light" => LAMPS.map(String::from).to_vec(),
            "pick_heat_then_place_in_recep" => vec!["microwave".into()],
            "pick_clean_then_place_in_recep" => vec!["faucet".into()],
            _ => Vec::new(),
        });
        StepFilter {
            held,
            sliced,
            object_into,
            movable_into,
            toggled,
            free: if slicing { knives.to_vec() } else { Vec::new() },
        }
    }

    /// Whether the step (`Action object [receptacle]`, or `Stop`) keeps to the parse.
    pub fn allows(&self, step: &str) -> bool {
        let Some(step) = PlanStep::parse(step) else {
            return true;
        };
        let object = step.object.to_lowercase();
        let target = step.receptacle.as_deref().map(str::to_lowercase);
        let may_hold = |o: &str| self.held.as_ref().is_none_or(|h| any_of(h, o));
        match step.action {
            StepAction::PickupObject => may_hold(&object),
            StepAction::SliceObject => self.sliced.as_ref().is_none_or(|s| any_of(s, &object)),
            StepAction::ToggleObjectOn | StepAction::ToggleObjectOff => {
                self.toggled.as_ref().is_none_or(|t| any_of(t, &object))
            }
            // A lamp is walked to only to be turned on: to the parse's lamp.
            StepAction::Navigation if LAMPS.contains(&object.as_str()) => {
                self.toggled.as_ref().is_none_or(|t| any_of(t, &object))
            }
            StepAction::PutObject => {
                let Some(into) = target else { return false };
                if !may_hold(&object) {
                    return false;
                }
                if any_of(&self.free, &object) {
                    return true;
                }
                if let Some((m, d)) = &self.movable_into {
                    if any_of(m, &object) {
                        return any_of(d, &into);
                    }
                }
                self.object_into.as_ref().is_none_or(|i| any_of(i, &into))
            }
            _ => true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::goal_parse::GoalParse;

    fn read(task: &str, object: &str, sliced: bool, dest: &str, movable: &str) -> ReadGoal {
        ReadGoal {
            parse: GoalParse {
                task_type: task.into(),
                object: object.into(),
                sliced,
                destination: dest.into(),
                movable: movable.into(),
            },
            confidence: [0.9; 5],
            alternatives: vec![Vec::new(); 5],
        }
    }

    /// Every step of the ground-truth plans below passes its own parse's filter; the drifts
    /// seen in the loop do not.
    #[test]
    fn ground_truth_plans_pass_and_drifts_do_not() {
        let cases = [
            (
                read(
                    "pick_cool_then_place_in_recep",
                    "Pan",
                    false,
                    "StoveBurner",
                    "",
                ),
                "Navigation stoveburner, PickupObject pan, Navigation fridge, OpenObject fridge, \
                 PutObject pan fridge, CloseObject fridge, OpenObject fridge, PickupObject pan, \
                 CloseObject fridge, Navigation stoveburner, PutObject pan stoveburner",
                vec![
                    "PickupObject pot",
                    "ToggleObjectOn microwave",
                    "PutObject pan countertop",
                ],
            ),
            (
                read(
                    "pick_and_place_with_movable_recep",
                    "Apple",
                    true,
                    "Fridge",
                    "Plate",
                ),
                "Navigation countertop, PickupObject butterknife, Navigation apple, SliceObject \
                 apple, Navigation fridge, OpenObject fridge, PutObject butterknife fridge, \
                 CloseObject fridge, Navigation countertop, PickupObject applesliced, Navigation \
                 plate, PutObject applesliced plate, PickupObject plate, Navigation fridge, \
                 OpenObject fridge, PutObject plate fridge, CloseObject fridge",
                vec![
                    "PutObject plate countertop",
                    "SliceObject tomato",
                    "PickupObject bowl",
                ],
            ),
            (
                read(
                    "pick_clean_then_place_in_recep",
                    "Cloth",
                    false,
                    "Cabinet",
                    "",
                ),
                "Navigation bathtubbasin, PickupObject cloth, Navigation sinkbasin, PutObject \
                 cloth sink, ToggleObjectOn faucet, ToggleObjectOff faucet, PickupObject cloth, \
                 Navigation cabinet, OpenObject cabinet, PutObject cloth cabinet, CloseObject \
                 cabinet",
                vec![
                    "SliceObject cloth",
                    "PutObject cloth garbagecan",
                    "PickupObject knife",
                ],
            ),
            (
                read("look_at_obj_in_light", "Laptop", false, "FloorLamp", ""),
                "Navigation sidetable, CloseObject laptop, PickupObject laptop, Navigation \
                 floorlamp, ToggleObjectOn floorlamp",
                vec![
                    "ToggleObjectOn desklamp",
                    "Navigation desklamp",
                    "PutObject laptop sidetable",
                ],
            ),
            (
                read("pick_two_obj_and_place", "Knife", false, "Drawer", ""),
                "Navigation diningtable, PickupObject knife, Navigation drawer, OpenObject \
                 drawer, PutObject knife drawer, CloseObject drawer",
                vec!["PickupObject bread", "PutObject knife diningtable"],
            ),
        ];
        for (r, plan, drifts) in cases {
            let f = StepFilter::new(&r, MIN_CONFIDENCE);
            for step in plan.split(", ") {
                assert!(f.allows(step), "{step} under {:?}", r.parse);
            }
            assert!(f.allows("Stop"));
            for step in drifts {
                assert!(!f.allows(step), "{step} under {:?}", r.parse);
            }
        }
    }

    /// A head below the bar constrains nothing of its own: a doubted destination lets the
    /// object go anywhere, a doubted object lets the hand take anything.
    #[test]
    fn doubted_heads_leave_their_steps_free() {
        let mut r = read("pick_and_place_simple", "Mug", false, "SideTable", "");
        let sure = StepFilter::new(&r, MIN_CONFIDENCE);
        assert!(!sure.allows("PutObject mug diningtable"));
        assert!(!sure.allows("PickupObject cup"));
        r.confidence[3] = 0.4;
        let f = StepFilter::new(&r, MIN_CONFIDENCE);
        assert!(f.allows("PutObject mug diningtable"));
        assert!(
            !f.allows("PickupObject cup"),
            "the object head is still sure"
        );
        r.confidence[1] = 0.3;
        let f = StepFilter::new(&r, MIN_CONFIDENCE);
        assert!(f.allows("PickupObject cup"));
        // Sink and SinkBasin are one place.
        let r = read(
            "pick_clean_then_place_in_recep",
            "Mug",
            false,
            "SinkBasin",
            "",
        );
        assert!(StepFilter::new(&r, MIN_CONFIDENCE).allows("PutObject mug sink"));
    }

    /// The parser's 13% ladle stands in for its spoon only where the scene shows a ladle and
    /// no spoon; its 15% desk lamp for its floor lamp likewise; an alternative under 10% never.
    #[test]
    fn the_scene_lets_a_likely_alternative_stand_in_for_an_unseen_choice() {
        let set = |c: &[&str]| {
            c.iter()
                .map(|s| s.to_string())
                .collect::<BTreeSet<String>>()
        };
        let mut r = read(
            "pick_clean_then_place_in_recep",
            "Spoon",
            false,
            "DiningTable",
            "",
        );
        r.alternatives[1] = vec![("Ladle".into(), 0.13), ("Spatula".into(), 0.004)];
        let ladle = "PickupObject ladle";
        assert!(!StepFilter::new(&r, MIN_CONFIDENCE).allows(ladle));
        let f = StepFilter::in_scene(
            &r,
            MIN_CONFIDENCE,
            &set(&["Ladle", "Spatula", "DiningTable"]),
        );
        assert!(f.allows(ladle) && f.allows("PutObject ladle sink"));
        assert!(
            f.allows("PickupObject spoon"),
            "the choice itself stays allowed"
        );
        assert!(!f.allows("PickupObject spatula"), "0.4% is not a stand-in");
        let f = StepFilter::in_scene(&r, MIN_CONFIDENCE, &set(&["Ladle", "Spoon"]));
        assert!(!f.allows(ladle), "a spoon was seen");
        let mut r = read("look_at_obj_in_light", "KeyChain", false, "FloorLamp", "");
        r.alternatives[3] = vec![("DeskLamp".into(), 0.15)];
        let f = StepFilter::in_scene(&r, MIN_CONFIDENCE, &set(&["DeskLamp", "Shelf"]));
        assert!(f.allows("Navigation desklamp") && f.allows("ToggleObjectOn desklamp"));
        assert!(!StepFilter::new(&r, MIN_CONFIDENCE).allows("ToggleObjectOn desklamp"));
    }
}
