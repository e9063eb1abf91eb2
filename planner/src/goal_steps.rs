//! Which steps a goal's parse allows: decoding keeps the plan on the objects the parser read.
//!
//! Why: the planning prompt holds the parser's sentence, and a static plan follows it, but the
//! loop asks again at every step with a fresh "I saw" and a grown memory, and there the decoder
//! drifts (valid_seen, bundled checkpoint: 80 of the episodes the oracle solves had a right
//! parse and yet an executed plan that names another object or destination — a pot for the
//! pan, bread for the second knife, the dining table for the side table, a tomato heated
//! for a cold one). A head constrains only where it is sure: a parse the parser doubts leaves
//! the decoder free to overrule it, as it rightly does in some episodes.
//!
//! The rules follow ALFRED's seven task types (`../shared/docs/alfred.md`): the hand only holds
//! the task's object, its sliced pieces, the knife that slices it and the movable receptacle;
//! the object goes only into its destination, the movable receptacle, or the appliance its type
//! passes through (sink, microwave, fridge); the movable receptacle goes only into the
//! destination; only the lamp (look_at), the microwave (heat) or the faucet (clean) is turned on
//! or off, and a lamp is walked to only to be turned on. Other Navigation, opening, closing and
//! `Stop` stay free: finding things is the scene's business, not the goal's.

use crate::goal_parse::ReadGoal;

/// A head at least this sure constrains the steps (the parser's probability of its label).
pub const MIN_CONFIDENCE: f32 = 0.5;

const LAMPS: [&str; 2] = ["desklamp", "floorlamp"];

/// The checks one goal's parse puts on steps (class names lower-case, as steps speak them).
#[derive(Clone, Debug, PartialEq)]
pub struct StepFilter {
    /// What the hand may pick up or put down; `None`: anything.
    held: Option<Vec<String>>,
    /// The object that may be sliced; `None`: anything. `Some("")`: nothing.
    sliced: Option<String>,
    /// Where the object (or its slices) may go; `None`: anywhere.
    object_into: Option<Vec<String>>,
    /// The movable receptacle and where it may go.
    movable_into: Option<(String, String)>,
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

impl StepFilter {
    /// The checks of `read` where its heads are at least `min_confidence` sure.
    pub fn new(read: &ReadGoal, min_confidence: f32) -> StepFilter {
        let p = &read.parse;
        let [task_sure, object_sure, sliced_sure, dest_sure, movable_sure] =
            read.confidence.map(|c| c >= min_confidence);
        let object = p.object.to_lowercase();
        let dest = p.destination.to_lowercase();
        let movable = p.movable.to_lowercase();
        let task = p.task_type.as_str();
        let knives = ["knife", "butterknife"].map(String::from);
        // Where the parse doubts slicing, both forms and the knives stay possible.
        let slicing = !sliced_sure || p.sliced;
        let held = (object_sure && task_sure && movable_sure && !object.is_empty()).then(|| {
            let mut h = vec![object.clone()];
            if slicing {
                h.push(format!("{object}sliced"));
                h.extend(knives.iter().cloned());
            }
            if !movable.is_empty() {
                h.push(movable.clone());
            }
            h
        });
        let sliced = if sliced_sure && !p.sliced {
            Some(String::new())
        } else {
            object_sure.then(|| object.clone())
        };
        let object_into = (task_sure && dest_sure && movable_sure && !dest.is_empty()).then(|| {
            let mut into = vec![dest.clone()];
            match task {
                "pick_clean_then_place_in_recep" => {
                    into.extend(["sink", "bathtub"].map(String::from));
                }
                "pick_heat_then_place_in_recep" => into.push("microwave".into()),
                "pick_cool_then_place_in_recep" => into.push("fridge".into()),
                _ => {}
            }
            if !movable.is_empty() {
                into.push(movable.clone());
            }
            into
        });
        let movable_into = (dest_sure && movable_sure && !movable.is_empty() && !dest.is_empty())
            .then(|| (movable.clone(), dest.clone()));
        let toggled = task_sure.then(|| match task {
            "look_at_obj_in_light" if dest_sure && !dest.is_empty() => vec![dest.clone()],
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
        let mut words = step.split_whitespace();
        let (Some(action), Some(object)) = (words.next(), words.next()) else {
            return true;
        };
        let object = object.to_lowercase();
        let target = words.next().map(str::to_lowercase);
        let may_hold = |o: &str| self.held.as_ref().is_none_or(|h| any_of(h, o));
        match action {
            "PickupObject" => may_hold(&object),
            "SliceObject" => self.sliced.as_ref().is_none_or(|s| same(s, &object)),
            "ToggleObjectOn" | "ToggleObjectOff" => {
                self.toggled.as_ref().is_none_or(|t| any_of(t, &object))
            }
            // A lamp is walked to only to be turned on: to the parse's lamp.
            "Navigation" if LAMPS.contains(&object.as_str()) => {
                self.toggled.as_ref().is_none_or(|t| any_of(t, &object))
            }
            "PutObject" => {
                let Some(into) = target else { return false };
                if !may_hold(&object) {
                    return false;
                }
                if any_of(&self.free, &object) {
                    return true;
                }
                if let Some((m, d)) = &self.movable_into {
                    if same(m, &object) {
                        return same(d, &into);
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
}
