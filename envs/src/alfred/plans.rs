//! Ground-truth high-level plans in LLM-Planner's format, and the HLP exact-match metric
//! (docs/alfred.md §12).

use std::fmt;

use serde::{Deserialize, Serialize};

use super::constants::Constants;
use super::trajectory::Trajectory;
use crate::action::Action;
use crate::error::{EnvError, Result};
use crate::object::ObjectId;

/// LLM-Planner's high-level vocabulary: a step's action, written as its name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum StepAction {
    Navigation,
    PickupObject,
    PutObject,
    OpenObject,
    CloseObject,
    ToggleObjectOn,
    ToggleObjectOff,
    SliceObject,
}

impl StepAction {
    /// Every action, Navigation first, then the interactions in ALFRED's order.
    pub const ALL: [StepAction; 8] = [
        StepAction::Navigation,
        StepAction::PickupObject,
        StepAction::PutObject,
        StepAction::OpenObject,
        StepAction::CloseObject,
        StepAction::ToggleObjectOn,
        StepAction::ToggleObjectOff,
        StepAction::SliceObject,
    ];

    /// The name plans write (and THOR's API action, for the interactions).
    pub fn name(self) -> &'static str {
        match self {
            StepAction::Navigation => "Navigation",
            StepAction::PickupObject => "PickupObject",
            StepAction::PutObject => "PutObject",
            StepAction::OpenObject => "OpenObject",
            StepAction::CloseObject => "CloseObject",
            StepAction::ToggleObjectOn => "ToggleObjectOn",
            StepAction::ToggleObjectOff => "ToggleObjectOff",
            StepAction::SliceObject => "SliceObject",
        }
    }

    /// The action a name writes, exactly (case matters, as in plans).
    pub fn parse(name: &str) -> Option<StepAction> {
        StepAction::ALL.into_iter().find(|a| a.name() == name)
    }

    /// The low-level action that does this step to `object` (`None` for Navigation).
    pub fn on(self, object: ObjectId) -> Option<Action> {
        Some(match self {
            StepAction::Navigation => return None,
            StepAction::PickupObject => Action::Pickup(object),
            StepAction::PutObject => Action::Put(object),
            StepAction::OpenObject => Action::Open(object),
            StepAction::CloseObject => Action::Close(object),
            StepAction::ToggleObjectOn => Action::ToggleOn(object),
            StepAction::ToggleObjectOff => Action::ToggleOff(object),
            StepAction::SliceObject => Action::Slice(object),
        })
    }
}

impl fmt::Display for StepAction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One step: `Action Object [Receptacle]`, names as THOR classes (CamelCase).
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct PlanStep {
    pub action: StepAction,
    pub object: String,
    pub receptacle: Option<String>,
}

impl PlanStep {
    pub fn new(action: StepAction, object: &str, receptacle: Option<&str>) -> PlanStep {
        PlanStep {
            action,
            object: object.to_string(),
            receptacle: receptacle.map(str::to_string),
        }
    }

    /// A step as plans write it, `"PutObject mug sink"`: a known action, the object and the
    /// receptacle if any (names kept as written; the controller matches any case). `None` for
    /// fewer than two words or an unknown action. The inverse of `Display` up to the names'
    /// case.
    pub fn parse(text: &str) -> Option<PlanStep> {
        let mut words = text.split_whitespace();
        let action = StepAction::parse(words.next()?)?;
        let object = words.next()?.to_string();
        let receptacle = words.next().map(str::to_string);
        Some(PlanStep {
            action,
            object,
            receptacle,
        })
    }

    pub fn is(&self, action: StepAction) -> bool {
        self.action == action
    }
}

impl fmt::Display for PlanStep {
    /// The string form: the action as is, the names lower-cased.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}", self.action, self.object.to_lowercase())?;
        if let Some(r) = &self.receptacle {
            write!(f, " {}", r.to_lowercase())?;
        }
        Ok(())
    }
}

/// A plan grouped by the expert's subgoals.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Plan {
    pub grouped: Vec<Vec<PlanStep>>,
}

impl Plan {
    pub fn steps(&self) -> impl Iterator<Item = &PlanStep> {
        self.grouped.iter().flatten()
    }

    /// `Navigation countertop, PickupObject fork, …`
    pub fn to_plan_string(&self) -> String {
        self.steps()
            .map(PlanStep::to_string)
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// The class an objectId names in a plan: a slice's `AppleSliced`, otherwise the first field
/// (`Sink` for `Sink|…|SinkBasin`).
pub fn plan_class(id: &ObjectId) -> String {
    let fields: Vec<&str> = id.as_str().split('|').collect();
    match fields.as_slice() {
        [_, _, _, _, fifth] if fifth.contains("Sliced") => {
            fifth.split('_').next().unwrap_or(fifth).to_string()
        }
        _ => id.first_field().to_string(),
    }
}

/// The ground-truth plan of a trajectory by the rule of docs/alfred.md §12.1: a GotoLocation
/// becomes one Navigation step to its (canonicalised) argument; every other subgoal becomes its
/// interactive low-level actions.
pub fn ground_truth_plan(t: &Trajectory, constants: &Constants) -> Result<Plan> {
    let data = |message: String| EnvError::Data {
        file: t.split.clone(),
        item: t.task.clone(),
        message,
    };
    let plan = t
        .plan
        .as_ref()
        .ok_or_else(|| data("no expert plan to convert (a test trajectory?)".into()))?;
    let mut grouped = Vec::new();
    for hp in &plan.high_pddl {
        match hp.discrete_action.action.as_str() {
            "NoOp" => {}
            "GotoLocation" => {
                let arg = hp.discrete_action.args.first().map_or("", String::as_str);
                let object = constants
                    .objects
                    .iter()
                    .find(|o| o.to_lowercase() == arg)
                    .ok_or_else(|| {
                        data(format!(
                            "subgoal {}: GotoLocation {arg:?} names no ALFRED object class",
                            hp.high_idx
                        ))
                    })?;
                grouped.push(vec![PlanStep::new(StepAction::Navigation, object, None)]);
            }
            _ => {
                let mut group = Vec::new();
                for low in plan
                    .low_actions
                    .iter()
                    .filter(|l| l.high_idx == hp.high_idx)
                {
                    let api = &low.api_action;
                    let Some(action) =
                        StepAction::parse(&api.action).filter(|a| *a != StepAction::Navigation)
                    else {
                        continue;
                    };
                    let object = api.object_id.as_ref().ok_or_else(|| {
                        data(format!(
                            "subgoal {}: {} without objectId",
                            hp.high_idx, api.action
                        ))
                    })?;
                    let receptacle = (action == StepAction::PutObject)
                        .then(|| {
                            api.receptacle_object_id
                                .as_ref()
                                .map(|r| ObjectId(r.clone()).first_field().to_string())
                        })
                        .flatten();
                    group.push(PlanStep {
                        action,
                        object: plan_class(&ObjectId(object.clone())),
                        receptacle,
                    });
                }
                grouped.push(group);
            }
        }
    }
    Ok(Plan { grouped })
}

/// A plan string parsed for scoring: leading "Next Plans:" stripped, steps split on commas,
/// trimmed, names lower-cased. `None` if a step is not `Action obj [recep]` with a known action.
pub fn parse_plan_string(text: &str) -> Option<Vec<PlanStep>> {
    let text = text.trim();
    let text = text.strip_prefix("Next Plans:").unwrap_or(text);
    text.split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|step| {
            let words: Vec<&str> = step.split_whitespace().collect();
            let (action, object, receptacle) = match words.as_slice() {
                [a, o] => (*a, *o, None),
                [a, o, r] => (*a, *o, Some(r.to_lowercase())),
                _ => return None,
            };
            Some(PlanStep {
                action: StepAction::parse(action)?,
                object: object.to_lowercase(),
                receptacle,
            })
        })
        .collect()
}

/// HLP: the predicted plan matches the ground truth exactly (no partial credit).
pub fn plans_match(predicted: &str, ground_truth: &str) -> bool {
    match (
        parse_plan_string(predicted),
        parse_plan_string(ground_truth),
    ) {
        (Some(p), Some(g)) => p == g,
        _ => false,
    }
}

/// The upper end of dynamic HLP: the completed steps agree with the ground truth as far as they
/// go (the whole plan, or a prefix of it; no steps at all is the empty prefix).
pub fn plan_is_prefix(completed: &str, ground_truth: &str) -> bool {
    match (
        parse_plan_string(completed),
        parse_plan_string(ground_truth),
    ) {
        (Some(c), Some(g)) => g.starts_with(&c),
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_reads_back_from_its_text() {
        let put = PlanStep {
            action: StepAction::PutObject,
            object: "ButterKnife".into(),
            receptacle: Some("SinkBasin".into()),
        };
        assert_eq!(put.to_string(), "PutObject butterknife sinkbasin");
        assert_eq!(
            PlanStep::parse("PutObject butterknife sinkbasin"),
            Some(PlanStep {
                action: StepAction::PutObject,
                object: "butterknife".into(),
                receptacle: Some("sinkbasin".into()),
            })
        );
        assert_eq!(
            PlanStep::parse("  Navigation   fridge "),
            Some(PlanStep {
                action: StepAction::Navigation,
                object: "fridge".into(),
                receptacle: None,
            })
        );
        assert_eq!(PlanStep::parse("Stop"), None);
        assert_eq!(PlanStep::parse("Walk fridge"), None);
        assert_eq!(PlanStep::parse("navigation fridge"), None);
        assert_eq!(PlanStep::parse(""), None);
    }

    #[test]
    fn every_action_reads_back_from_its_name_and_serializes_as_it() {
        for a in StepAction::ALL {
            assert_eq!(StepAction::parse(a.name()), Some(a));
            assert_eq!(
                serde_json::to_string(&a).unwrap(),
                format!("\"{}\"", a.name())
            );
        }
        let names: Vec<&str> = StepAction::ALL.iter().map(|a| a.name()).collect();
        assert_eq!(
            names.join(" "),
            "Navigation PickupObject PutObject OpenObject CloseObject ToggleObjectOn \
             ToggleObjectOff SliceObject"
        );
        let id = ObjectId("Mug|1|2|3".into());
        assert_eq!(StepAction::Navigation.on(id.clone()), None);
        assert_eq!(StepAction::PutObject.on(id.clone()), Some(Action::Put(id)));
    }

    #[test]
    fn plan_classes_follow_llm_planner() {
        let id = |s: &str| ObjectId(s.into());
        assert_eq!(
            plan_class(&id("Apple|+01.41|+01.20|-01.00|AppleSliced_1")),
            "AppleSliced"
        );
        assert_eq!(
            plan_class(&id("Sink|-01.99|+01.14|-00.98|SinkBasin")),
            "Sink"
        );
        assert_eq!(
            plan_class(&id("Bathtub|-01.28|+00.28|-02.53|BathtubBasin")),
            "Bathtub"
        );
        assert_eq!(plan_class(&id("Fridge|-02.10|+00.00|+01.07")), "Fridge");
    }

    #[test]
    fn plan_strings_parse_and_match_exactly() {
        let gt = "Navigation countertop, PickupObject fork, PutObject fork sink";
        assert!(plans_match(
            "Next Plans: Navigation countertop,PickupObject Fork, PutObject fork Sink",
            gt
        ));
        assert!(!plans_match("Navigation countertop, PickupObject fork", gt));
        assert!(!plans_match(
            "Navigation countertop, PickupObject knife, PutObject fork sink",
            gt
        ));
        assert!(!plans_match(
            "Walk countertop, PickupObject fork, PutObject fork sink",
            gt
        ));
        assert_eq!(parse_plan_string("PickupObject"), None);
        assert!(plan_is_prefix(
            "Navigation countertop, PickupObject fork",
            gt
        ));
        assert!(plan_is_prefix(gt, gt));
        assert!(plan_is_prefix("", gt));
        assert!(!plan_is_prefix(
            "Navigation countertop, PickupObject knife",
            gt
        ));
        assert!(!plan_is_prefix(&format!("{gt}, PickupObject fork"), gt));
        let step = PlanStep {
            action: StepAction::PutObject,
            object: "ButterKnife".into(),
            receptacle: Some("Sink".into()),
        };
        assert_eq!(step.to_string(), "PutObject butterknife sink");
    }
}
