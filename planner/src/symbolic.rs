//! The symbolic planner: a task's plan from its parameters and the true scene state, following
//! the expert generator's templates (docs/alfred.md §9, §12.1). It needs no expert trajectory, so
//! it also plans for test tasks; it is the HLP ceiling a planner with perfect perception reaches.
//!
//! Choices the generator made at random cannot be recovered: which instance of a class it took
//! (we take the one nearest the agent) and where it put the knife after slicing (we put it back
//! where it lay).

use envs::alfred::{Goal, Plan, PlanStep, StepAction, TaskType};
use envs::{ObjectId, ObjectState, WorldState};

fn step(action: StepAction, object: &str, receptacle: Option<&str>) -> PlanStep {
    PlanStep::new(action, object, receptacle)
}

/// A Put names the receptacle by its id's first field: a sink basin is `Sink`.
fn put_name(class: &str) -> &str {
    match class {
        "SinkBasin" => "Sink",
        "BathtubBasin" => "Bathtub",
        c => c,
    }
}

fn openable(class: &str) -> bool {
    matches!(
        class,
        "Fridge" | "Cabinet" | "Drawer" | "Microwave" | "Safe" | "Box"
    )
}

/// The instances a plan uses where the scene has several of a class. `None` takes the one
/// nearest the agent.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Choice {
    pub target: Option<ObjectId>,
    pub knife: Option<ObjectId>,
    pub second: Option<ObjectId>,
    pub mrecep: Option<ObjectId>,
}

struct Planner<'a> {
    state: &'a WorldState,
    groups: Vec<Vec<PlanStep>>,
    /// Objects already used, so `two_obj` takes a second instance.
    used: Vec<&'a str>,
}

impl<'a> Planner<'a> {
    /// The `chosen` instance when it matches and is unused, else the one nearest the agent.
    fn pick(
        &self,
        chosen: &Option<ObjectId>,
        matches: impl Fn(&ObjectState) -> bool,
    ) -> Option<&'a ObjectState> {
        let (ax, az) = (self.state.agent.x_m(), self.state.agent.z_m());
        let all: Vec<&'a ObjectState> = self
            .state
            .objects
            .iter()
            .filter(|o| matches(o) && !self.used.contains(&o.id.as_str()))
            .collect();
        if let Some(o) = chosen
            .as_ref()
            .and_then(|id| all.iter().find(|o| &o.id == id))
        {
            return Some(o);
        }
        all.into_iter().min_by(|a, b| {
            let d = |o: &ObjectState| (o.position[0] - ax).hypot(o.position[2] - az);
            d(a).total_cmp(&d(b))
        })
    }

    fn parent_of(&self, o: &ObjectState) -> Option<&'a ObjectState> {
        o.parent_receptacles
            .first()
            .and_then(|p| self.state.object(p))
    }

    fn navigate(&mut self, class: &str) {
        self.groups
            .push(vec![step(StepAction::Navigation, class, None)]);
    }

    /// Go to where `o` lies and pick it up (opening its container around the pickup).
    fn fetch(&mut self, o: &'a ObjectState, class: &str) {
        self.used.push(o.id.as_str());
        let parent = self.parent_of(o);
        self.navigate(parent.map_or(class, |p| p.object_type.as_str()));
        let mut group = Vec::new();
        match parent.filter(|p| openable(&p.object_type) && !p.is_open) {
            Some(c) => {
                group.push(step(StepAction::OpenObject, &c.object_type, None));
                group.push(step(StepAction::PickupObject, class, None));
                group.push(step(StepAction::CloseObject, &c.object_type, None));
            }
            None => group.push(step(StepAction::PickupObject, class, None)),
        }
        self.groups.push(group);
    }

    fn put(&mut self, class: &str, receptacle: &str) {
        self.navigate(receptacle);
        self.put_here(class, receptacle);
    }

    fn put_here(&mut self, class: &str, receptacle: &str) {
        let name = put_name(receptacle);
        self.groups.push(if openable(receptacle) {
            vec![
                step(StepAction::OpenObject, receptacle, None),
                step(StepAction::PutObject, class, Some(name)),
                step(StepAction::CloseObject, receptacle, None),
            ]
        } else {
            vec![step(StepAction::PutObject, class, Some(name))]
        });
    }
}

/// The plan for `goal` in `state` (the scene as the episode starts), or `None` when the scene
/// lacks a needed object.
pub fn plan(goal: &Goal, state: &WorldState) -> Option<Plan> {
    plan_with(goal, state, &Choice::default())
}

/// The plan for `goal` with the instances of `choice` (the nearest where it names none).
pub fn plan_with(goal: &Goal, state: &WorldState, choice: &Choice) -> Option<Plan> {
    let mut p = Planner {
        state,
        groups: Vec::new(),
        used: Vec::new(),
    };
    let sliced = goal.object.ends_with("Sliced");
    let whole = goal.object.trim_end_matches("Sliced").to_string();
    let is = |class: &str| {
        let class = class.to_string();
        move |o: &ObjectState| o.object_type == class
    };
    let target = p.pick(&choice.target, is(&whole))?;
    if sliced {
        let knife = p.pick(&choice.knife, is_knife)?;
        let knife_home = p.parent_of(knife).map(|r| r.object_type.clone());
        p.fetch(knife, &knife.object_type);
        p.navigate(&whole);
        let container = p
            .parent_of(target)
            .filter(|c| openable(&c.object_type) && !c.is_open);
        p.groups.push(match container {
            Some(c) => vec![
                step(StepAction::OpenObject, &c.object_type, None),
                step(StepAction::SliceObject, &whole, None),
                step(StepAction::CloseObject, &c.object_type, None),
            ],
            None => vec![step(StepAction::SliceObject, &whole, None)],
        });
        let home = knife_home.unwrap_or_else(|| "CounterTop".to_string());
        p.put(&knife.object_type, &home);
    }
    let class = goal.object.as_str();
    p.fetch(target, class);
    match goal.task_type {
        TaskType::PickAndPlaceSimple => p.put(class, &goal.parent),
        TaskType::PickTwoObjAndPlace => {
            p.put(class, &goal.parent);
            let second = p.pick(&choice.second, is(&whole))?;
            p.fetch(second, class);
            p.put(class, &goal.parent);
        }
        TaskType::LookAtObjInLight => {
            p.navigate(&goal.toggle);
            p.groups
                .push(vec![step(StepAction::ToggleObjectOn, &goal.toggle, None)]);
        }
        TaskType::PickHeatThenPlaceInRecep => {
            p.navigate("Microwave");
            let m = "Microwave";
            p.groups.push(vec![
                step(StepAction::OpenObject, m, None),
                step(StepAction::PutObject, class, Some(m)),
                step(StepAction::CloseObject, m, None),
                step(StepAction::ToggleObjectOn, m, None),
                step(StepAction::ToggleObjectOff, m, None),
                step(StepAction::OpenObject, m, None),
                step(StepAction::PickupObject, class, None),
                step(StepAction::CloseObject, m, None),
            ]);
            p.put(class, &goal.parent);
        }
        TaskType::PickCoolThenPlaceInRecep => {
            p.navigate("Fridge");
            let f = "Fridge";
            p.groups.push(vec![
                step(StepAction::OpenObject, f, None),
                step(StepAction::PutObject, class, Some(f)),
                step(StepAction::CloseObject, f, None),
                step(StepAction::OpenObject, f, None),
                step(StepAction::PickupObject, class, None),
                step(StepAction::CloseObject, f, None),
            ]);
            p.put(class, &goal.parent);
        }
        TaskType::PickCleanThenPlaceInRecep => {
            p.navigate("SinkBasin");
            p.groups.push(vec![
                step(StepAction::PutObject, class, Some("Sink")),
                step(StepAction::ToggleObjectOn, "Faucet", None),
                step(StepAction::ToggleObjectOff, "Faucet", None),
                step(StepAction::PickupObject, class, None),
            ]);
            p.put(class, &goal.parent);
        }
        TaskType::PickAndPlaceWithMovableRecep => {
            // The generator goes to the movable receptacle itself (no receptacle subgoal
            // follows), skipping the trip when it stands where the object was.
            let m = p.pick(&choice.mrecep, is(&goal.mrecep))?;
            let m_class = m.object_type.clone();
            let m_parent = p.parent_of(m);
            if m_parent.map(|r| &r.id) != p.parent_of(target).map(|r| &r.id) {
                p.navigate(&m_class);
            }
            let put = step(StepAction::PutObject, class, Some(put_name(&m_class)));
            let pick = step(StepAction::PickupObject, &m_class, None);
            p.groups.push(
                match m_parent.filter(|c| openable(&c.object_type) && !c.is_open) {
                    Some(c) => vec![
                        step(StepAction::OpenObject, &c.object_type, None),
                        put,
                        pick,
                        step(StepAction::CloseObject, &c.object_type, None),
                    ],
                    None => vec![put, pick],
                },
            );
            p.put(&m_class, &goal.parent);
        }
    }
    Some(Plan { grouped: p.groups })
}

fn is_knife(o: &ObjectState) -> bool {
    o.object_type == "Knife" || o.object_type == "ButterKnife"
}

/// At most this many instance choices are enumerated per episode.
pub const MAX_CHOICES: usize = 4096;

/// Every plan the generator could have made for `goal` in `state`, one per combination of
/// instances (target, knife, second target, movable receptacle), with repeats: a plan made by
/// more combinations was more likely under a uniform choice.
pub fn plans_of_every_choice(goal: &Goal, state: &WorldState) -> Vec<Plan> {
    let whole = goal.object.trim_end_matches("Sliced");
    let ids = |m: &dyn Fn(&ObjectState) -> bool| -> Vec<Option<ObjectId>> {
        state
            .objects
            .iter()
            .filter(|o| m(o))
            .map(|o| Some(o.id.clone()))
            .collect()
    };
    let one = vec![None];
    let targets = ids(&|o| o.object_type == whole);
    let knives = if goal.object.ends_with("Sliced") {
        ids(&is_knife)
    } else {
        one.clone()
    };
    let seconds = if goal.task_type == TaskType::PickTwoObjAndPlace {
        targets.clone()
    } else {
        one.clone()
    };
    let mreceps = if goal.task_type == TaskType::PickAndPlaceWithMovableRecep {
        ids(&|o| o.object_type == goal.mrecep)
    } else {
        one
    };
    let mut plans = Vec::new();
    'all: for target in &targets {
        for knife in &knives {
            for second in seconds.iter().filter(|s| s.is_none() || *s != target) {
                for mrecep in &mreceps {
                    if plans.len() == MAX_CHOICES {
                        break 'all;
                    }
                    let choice = Choice {
                        target: target.clone(),
                        knife: knife.clone(),
                        second: second.clone(),
                        mrecep: mrecep.clone(),
                    };
                    plans.extend(plan_with(goal, state, &choice));
                }
            }
        }
    }
    plans
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obj(id: &str, parent: Option<&str>, open: bool) -> ObjectState {
        let oid = ObjectId(id.to_string());
        ObjectState {
            object_type: oid.object_type().to_string(),
            position: oid.position().unwrap(),
            id: oid,
            pickupable: true,
            receptacle: true,
            openable: false,
            toggleable: false,
            sliceable: false,
            is_open: open,
            is_toggled: false,
            is_sliced: false,
            is_dirty: false,
            visible: false,
            receptacle_object_ids: vec![],
            parent_receptacles: parent
                .map(|p| ObjectId(p.to_string()))
                .into_iter()
                .collect(),
        }
    }

    fn goal(task_type: TaskType, object: &str, parent: &str) -> Goal {
        Goal {
            task_type,
            object: object.into(),
            parent: parent.into(),
            toggle: String::new(),
            mrecep: String::new(),
        }
    }

    #[test]
    fn a_cool_task_from_a_closed_cabinet_follows_the_generator_template() {
        let state = WorldState {
            objects: vec![
                obj("Cabinet|+01.00|+00.50|+01.00", None, false),
                obj(
                    "Mug|+01.00|+00.40|+01.00",
                    Some("Cabinet|+01.00|+00.50|+01.00"),
                    false,
                ),
                obj(
                    "Mug|+05.00|+00.90|+05.00",
                    Some("CounterTop|+05.00|+00.90|+05.00"),
                    false,
                ),
                obj("CounterTop|+05.00|+00.90|+05.00", None, false),
                obj("Fridge|+02.00|+00.00|+02.00", None, false),
                obj("Sink|+03.00|+00.90|+03.00|SinkBasin", None, false),
            ],
            ..WorldState::default()
        };
        let p = plan(
            &goal(TaskType::PickCoolThenPlaceInRecep, "Mug", "SinkBasin"),
            &state,
        )
        .unwrap();
        assert_eq!(
            p.to_plan_string(),
            "Navigation cabinet, OpenObject cabinet, PickupObject mug, CloseObject cabinet, \
             Navigation fridge, OpenObject fridge, PutObject mug fridge, CloseObject fridge, \
             OpenObject fridge, PickupObject mug, CloseObject fridge, Navigation sinkbasin, PutObject mug sink"
        );
        // Either mug could have been the generator's: one plan per choice, the cabinet's first.
        let every: Vec<String> =
            plans_of_every_choice(&goal(TaskType::PickAndPlaceSimple, "Mug", "Fridge"), &state)
                .iter()
                .map(Plan::to_plan_string)
                .collect();
        assert_eq!(
            every,
            [
                "Navigation cabinet, OpenObject cabinet, PickupObject mug, CloseObject cabinet, \
                 Navigation fridge, OpenObject fridge, PutObject mug fridge, CloseObject fridge",
                "Navigation countertop, PickupObject mug, \
                 Navigation fridge, OpenObject fridge, PutObject mug fridge, CloseObject fridge",
            ]
        );
        // No mug at all: no plan.
        assert!(plan(
            &goal(TaskType::PickAndPlaceSimple, "Apple", "Fridge"),
            &state
        )
        .is_none());
    }
}
