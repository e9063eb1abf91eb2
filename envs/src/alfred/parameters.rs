//! Goal understanding: does a plan name the task's parameters (`pddl_params`)? Exact-match HLP
//! also punishes the generator's random instance choices (which counter the apple came from);
//! this asks only whether the plan acts on the right things: the object, where it must end up,
//! the movable receptacle that carries it, the lamp to look under.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use super::plans::{parse_plan_string, PlanStep, StepAction};
use super::trajectory::PddlParams;

/// Which of the task's parameters a plan names. A parameter the task type lacks counts as named.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ParametersNamed {
    /// Some step picks up, slices or puts the object (for a sliced task, its `…Sliced` form, or
    /// the whole object that the plan slices).
    pub object: bool,
    /// When the plan's steps are played out, the object ends in the destination (two of them for
    /// pick_two; with a movable receptacle, inside that receptacle, which is in the destination).
    pub destination: bool,
    /// The object ends inside the movable receptacle.
    pub movable: bool,
    /// Some `ToggleObjectOn` turns on the lamp (look_at_obj_in_light).
    pub lamp: bool,
}

impl ParametersNamed {
    pub fn all(&self) -> bool {
        self.object && self.destination && self.movable && self.lamp
    }
}

/// Plans write `PutObject x sink` but `Navigation sinkbasin` (docs/alfred.md §12.1): a basin
/// and its sink (or bathtub) are one destination.
fn receptacle(name: &str) -> String {
    let lower = name.to_lowercase();
    match lower.strip_suffix("basin") {
        Some(base @ ("sink" | "bathtub")) => base.to_string(),
        _ => lower,
    }
}

/// Where a plan leaves things, by class: how many objects of a class it put into each
/// receptacle class and did not take out again. Experts do not always put last what the goal
/// asks for: some put the movable receptacle at the destination first and then the object into
/// it, some slice an apple where it already lies (the slices stay there).
#[derive(Default)]
struct Placed {
    /// (class, receptacle) → objects put there and still there.
    count: HashMap<(String, String), usize>,
    /// Where a class was last put.
    at: HashMap<String, String>,
}

/// Where the agent is, by the receptacle a step names: a pickup takes back what was put
/// there only when the agent is where it was put (pick_two fetches its second object elsewhere).
fn place_of(step: &PlanStep) -> Option<String> {
    match step.action {
        StepAction::Navigation | StepAction::OpenObject => Some(receptacle(&step.object)),
        StepAction::PutObject => step.receptacle.as_deref().map(receptacle),
        _ => None,
    }
}

impl Placed {
    fn of(steps: &[PlanStep]) -> Placed {
        let mut p = Placed::default();
        let mut here: Option<String> = None;
        for step in steps {
            let object = &step.object;
            match step.action {
                StepAction::PutObject => {
                    let r = step
                        .receptacle
                        .as_deref()
                        .map(receptacle)
                        .unwrap_or_default();
                    *p.count.entry((object.clone(), r.clone())).or_default() += 1;
                    p.at.insert(object.clone(), r);
                }
                StepAction::PickupObject if p.at.get(object) == here.as_ref() => {
                    if let Some(r) = p.at.remove(object) {
                        if let Some(n) = p.count.get_mut(&(object.clone(), r)) {
                            *n = n.saturating_sub(1);
                        }
                    }
                }
                StepAction::SliceObject => {
                    if let Some(r) = p.at.remove(object) {
                        let n = p.count.remove(&(object.clone(), r.clone())).unwrap_or(0);
                        let sliced = format!("{object}sliced");
                        *p.count.entry((sliced.clone(), r.clone())).or_default() += n;
                        p.at.insert(sliced, r);
                    }
                }
                _ => {}
            }
            if let Some(place) = place_of(step) {
                here = Some(place);
            }
        }
        p
    }

    fn count(&self, object: &str, recep: &str) -> usize {
        self.count
            .get(&(object.to_string(), recep.to_string()))
            .copied()
            .unwrap_or(0)
    }
}

/// Score a plan string (`Navigation countertop, PickupObject fork, …`) against the task's
/// parameters. An unparsable plan names nothing.
pub fn parameters_named(plan: &str, task_type: &str, params: &PddlParams) -> ParametersNamed {
    let Some(steps) = parse_plan_string(plan) else {
        return ParametersNamed::default();
    };
    let whole = params.object_target.to_lowercase();
    let object = if params.object_sliced {
        format!("{whole}sliced")
    } else {
        whole.clone()
    };
    let mrecep = receptacle(&params.mrecep_target);
    let parent = receptacle(&params.parent_target);
    let placed = Placed::of(&steps);
    let need = if task_type == "pick_two_obj_and_place" {
        2
    } else {
        1
    };
    let in_mrecep = placed.count(&object, &mrecep) >= 1;
    ParametersNamed {
        object: steps.iter().any(|s| {
            s.object == object
                || (params.object_sliced && s.object == whole && s.is(StepAction::SliceObject))
        }),
        destination: parent.is_empty()
            || if mrecep.is_empty() {
                placed.count(&object, &parent) >= need
            } else {
                in_mrecep && placed.count(&mrecep, &parent) >= 1
            },
        movable: mrecep.is_empty() || in_mrecep,
        lamp: params.toggle_target.is_empty()
            || steps.iter().any(|s| {
                s.is(StepAction::ToggleObjectOn) && s.object == params.toggle_target.to_lowercase()
            }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SIMPLE: &str = "pick_and_place_simple";

    fn params(object: &str, parent: &str, toggle: &str, mrecep: &str, sliced: bool) -> PddlParams {
        PddlParams::new(object, parent, toggle, mrecep, sliced)
    }

    #[test]
    fn a_plan_read_backwards_misses_the_destination() {
        // "Move the mug from the desk to the shelf."
        let p = params("Mug", "Shelf", "", "", false);
        let right = "Navigation desk, PickupObject mug, Navigation shelf, PutObject mug shelf";
        let backwards = "Navigation shelf, PickupObject mug, Navigation desk, PutObject mug desk";
        assert!(parameters_named(right, SIMPLE, &p).all());
        let b = parameters_named(backwards, SIMPLE, &p);
        assert!(b.object && !b.destination && !b.all());
        // Another object at the right place names the destination but not the object.
        let cup = parameters_named("PickupObject cup, PutObject cup shelf", SIMPLE, &p);
        assert!(!cup.object && !cup.destination);
    }

    #[test]
    fn basins_are_their_sinks_and_slices_are_the_sliced_form() {
        let p = params("Apple", "SinkBasin", "", "", true);
        let plan = "PickupObject knife, SliceObject apple, PutObject knife countertop, \
                    PickupObject applesliced, Navigation sinkbasin, PutObject applesliced sink";
        assert!(parameters_named(plan, SIMPLE, &p).all());
        let whole = parameters_named("PickupObject apple, PutObject apple sink", SIMPLE, &p);
        assert!(!whole.object && !whole.destination);
        assert_eq!(receptacle("BathtubBasin"), "bathtub");
        // An apple put into the pan and sliced there leaves its slices in the pan.
        let q = params("Apple", "CounterTop", "", "Pan", true);
        let in_place = "PickupObject pan, PutObject pan countertop, PickupObject apple, \
                        PutObject apple pan, PickupObject knife, SliceObject apple";
        assert!(parameters_named(in_place, "pick_and_place_with_movable_recep", &q).all());
        assert_eq!(receptacle("CounterTop"), "countertop");
    }

    #[test]
    fn the_final_put_decides_the_destination() {
        // Cooling puts the potato into the fridge first; the destination is the last put.
        let p = params("Potato", "CounterTop", "", "", false);
        let cooled = "PickupObject potato, OpenObject fridge, PutObject potato fridge, \
                      CloseObject fridge, OpenObject fridge, PickupObject potato, \
                      CloseObject fridge, PutObject potato countertop";
        assert!(parameters_named(cooled, SIMPLE, &p).all());
        let left_in_fridge = "PickupObject potato, PutObject potato fridge";
        assert!(!parameters_named(left_in_fridge, SIMPLE, &p).destination);
    }

    #[test]
    fn movable_receptacles_and_lamps_are_parameters_too() {
        let p = params("Pencil", "Desk", "", "Mug", false);
        let carried =
            "PickupObject pencil, PutObject pencil mug, PickupObject mug, PutObject mug desk";
        assert!(parameters_named(carried, SIMPLE, &p).all());
        // The receptacle may go to the destination first and the object into it after.
        let first =
            "PickupObject mug, PutObject mug desk, PickupObject pencil, PutObject pencil mug";
        assert!(parameters_named(first, SIMPLE, &p).all());
        let direct = parameters_named("PickupObject pencil, PutObject pencil desk", SIMPLE, &p);
        assert!(!direct.movable && !direct.destination);

        // Two of them for pick_two; a second put of the same one does not count.
        let two = params("Pencil", "Desk", "", "", false);
        let both =
            "PickupObject pencil, PutObject pencil desk, Navigation bed, PickupObject pencil, \
                    Navigation desk, PutObject pencil desk";
        let same = "PickupObject pencil, PutObject pencil desk, PickupObject pencil, PutObject pencil desk";
        assert!(!parameters_named(same, "pick_two_obj_and_place", &two).destination);
        let moved = "PickupObject pencil, PutObject pencil desk, PickupObject pencil, PutObject pencil shelf";
        assert!(parameters_named(both, "pick_two_obj_and_place", &two).all());
        assert!(!parameters_named(moved, "pick_two_obj_and_place", &two).destination);
        assert!(parameters_named(moved, SIMPLE, &two).object);

        let lamp = params("Watch", "", "DeskLamp", "", false);
        assert!(
            parameters_named("PickupObject watch, ToggleObjectOn desklamp", SIMPLE, &lamp).all()
        );
        let floor = parameters_named(
            "PickupObject watch, ToggleObjectOn floorlamp",
            SIMPLE,
            &lamp,
        );
        assert!(floor.object && floor.destination && !floor.lamp);
        assert_eq!(
            parameters_named("Walk north", SIMPLE, &lamp),
            ParametersNamed::default()
        );
    }
}
