//! An HLSM-style low-level controller (docs/controller.md): it turns one high-level step into
//! low-level actions using only what the agent has observed — an obstacle map from depth and
//! bumps, where classes were seen, and the segmentation of the current frame.
//!
//! Navigation picks a standing pose near the target class from which it is in reach and in
//! view, walks the shortest known path (re-planned after every action), explores frontiers with
//! look-arounds while the class is unseen, and tilts the camera onto the target. Interactions
//! take the class's mask from the segmentation and resolve it to an object by IoU; a failed
//! interaction is retried from the best pose the interaction-pose search ([`pose`]) has not
//! tried yet. A pickup whose object no frame has shown first surveys the receptacle the plan
//! led to, from poses facing the parts of it not yet faced (90° turns with a 60° field of view
//! leave every diagonal unseen). What the agent put away itself it takes back where it put it.
//! With nothing left to explore, it steps into cells its map cannot rule out.
//!
//! `Body` is split by what it does: this module holds its state, its actions and the step
//! dispatch; [`navigate`] the walking, [`interact`] the interactions and the searches for an
//! object.

mod interact;
pub mod map;
pub mod mask;
mod navigate;
pub mod path;
pub mod pose;

use std::collections::HashSet;

use envs::alfred::{Budget, Limits, PlanStep, StepAction};
use envs::geometry::{Cell, Pose, HORIZON_MIN_DEG};
use envs::{Action, ActionFailure, Env, ObjectId, Observation, StepOutcome};
use serde::{Deserialize, Serialize};

use map::KnownMap;

/// Nearest and farthest horizontal standing distance from a target, metres.
const STAND_MIN_M: f64 = 0.3;
const STAND_MAX_M: f64 = 1.25;
/// Low-level actions one navigation may take before giving up.
const NAV_BUDGET: usize = 150;
/// Standing poses an interaction tries before the step fails.
const POSE_TRIES: usize = 3;
/// Other containers of the opened one's class a pickup looks in when its object is not inside.
const CONTAINER_TRIES: usize = 4;
/// How many other objects of the navigated class a pickup looks on.
const SURFACE_TRIES: usize = 3;
/// Poses around the navigated receptacle a pickup looks from before anything else, when its
/// object was never seen (it may lie where no look so far pointed: 90° turns and a 60° field
/// of view leave a wedge unseen on every diagonal).
const SURVEY_POSES: usize = 4;
/// A survey pose covers the parts of the receptacle within this horizontal distance and this
/// angle off its heading.
const SURVEY_REACH_M: f64 = 1.5;
const SURVEY_HALF_ANGLE_DEG: f64 = 25.0;
/// Look-arounds while exploring are more than this many cells apart.
const LOOK_SPACING: i32 = 3;
/// Steps into cells no frame has shown, per episode, once nothing else is left to explore.
const PROBES: usize = 4;
/// Breadth-first search bound (a room has a few hundred cells × 4 headings).
const SEARCH_STATES: usize = 40_000;

/// One executed low-level action, as episode logs record it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LowLevelRecord {
    pub pose_before: envs::Pose,
    pub action: Action,
    pub failure: Option<ActionFailure>,
}

/// Watches every frame the body sees (the scene memory's update hook).
pub trait FrameSink {
    fn frame(&mut self, obs: &Observation) -> anyhow::Result<()>;
}

/// A sink the body borrows: the loop's planner watches the frames while the loop keeps it.
impl<T: FrameSink + ?Sized> FrameSink for &mut T {
    fn frame(&mut self, obs: &Observation) -> anyhow::Result<()> {
        (**self).frame(obs)
    }
}

impl FrameSink for () {
    fn frame(&mut self, _: &Observation) -> anyhow::Result<()> {
        Ok(())
    }
}

/// Why a high-level step did not complete.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum StepFailure {
    /// ALFRED's step or failure limit ended the episode.
    OutOfBudget,
    /// The class was never seen, or no known path leads near it.
    NotFound(String),
    /// The step's action does not exist, or it names no object.
    Invalid(String),
    /// Every standing pose and candidate object was refused.
    Refused(String),
    /// The step's object never came into view, from any pose or search: it is not where the
    /// plan led (the loop asks the planner for another place).
    Unseen(String),
}

impl std::fmt::Display for StepFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StepFailure::OutOfBudget => f.write_str("ALFRED's step or failure budget is spent"),
            StepFailure::NotFound(c) => write!(f, "no reachable {c} was found"),
            StepFailure::Invalid(s) => write!(f, "not an executable step: {s}"),
            StepFailure::Refused(r) => write!(f, "the simulator refused: {r}"),
            StepFailure::Unseen(c) => write!(f, "{c} never came into view"),
        }
    }
}

/// The agent's body: the environment, what it has learnt of the room, and ALFRED's budget.
pub struct Body<'e, E: Env + ?Sized, S: FrameSink> {
    env: &'e mut E,
    pub sink: S,
    pub map: KnownMap,
    pub obs: Observation,
    pub budget: Budget,
    limits: Limits,
    pub log: Vec<LowLevelRecord>,
    /// Cells already looked around from while exploring.
    looked: HashSet<Cell>,
    /// Moves into unknown cells so far ([`PROBES`]).
    probes: usize,
    /// Objects this agent has put down, and the last one since the last navigation: a pickup
    /// right after a put (cooling, heating, rinsing) takes that object back, any other pickup
    /// leaves placed objects alone (the second object of a pair).
    /// (object, the receptacle it was put on or into).
    placed: Vec<(ObjectId, ObjectId)>,
    recent_put: Option<ObjectId>,
    held: Option<ObjectId>,
    /// The object of the last interaction: of several visible candidates, an interaction takes
    /// the one nearest to it (the faucet of the sink just used).
    last_target: Option<ObjectId>,
    /// The container this agent opened last, until the next navigation: a pickup that finds
    /// nothing in it looks in the others of its class (the expert may have opened another).
    last_opened: Option<ObjectId>,
    /// The receptacles this agent put something into: a later Navigation to or put into that
    /// class goes to the same one (both objects of a pair in one receptacle, as the goal asks),
    /// and a pickup of that class right after takes it (the pot the sponge went into).
    put_into: Vec<(ObjectId, Pose)>,
    /// The class of the last Navigation: a pickup that finds nothing where it led looks on the
    /// other known objects of that class (the expert's side table may be the other one).
    /// (class, the object of that class nearest to where it ended).
    last_nav: Option<(String, Option<ObjectId>)>,
    /// The object the last refusal "not visible within reach" named, during one interaction.
    last_refused: Option<ObjectId>,
}

/// The result of one low-level action.
enum Acted {
    Ok,
    Failed(ActionFailure),
    OutOfBudget,
}

impl<'e, E: Env + ?Sized, S: FrameSink> Body<'e, E, S> {
    /// Take over after `env.reset`: observe the start.
    pub fn new(env: &'e mut E, mut sink: S, limits: Limits) -> anyhow::Result<Self> {
        let obs = env.observe()?;
        let mut map = KnownMap::default();
        map.update(&obs);
        sink.frame(&obs)?;
        Ok(Body {
            env,
            sink,
            map,
            obs,
            budget: Budget::default(),
            limits,
            log: Vec::new(),
            looked: HashSet::new(),
            probes: 0,
            placed: Vec::new(),
            recent_put: None,
            held: None,
            last_target: None,
            last_opened: None,
            put_into: Vec::new(),
            last_nav: None,
            last_refused: None,
        })
    }

    pub fn env(&self) -> &E {
        self.env
    }

    pub fn exhausted(&self) -> bool {
        !self.budget.may_act(&self.limits)
    }

    fn act(&mut self, action: Action) -> anyhow::Result<Acted> {
        if self.exhausted() {
            return Ok(Acted::OutOfBudget);
        }
        let before = self.obs.pose;
        let StepOutcome { failure, pose } = self.env.step(&action)?;
        self.budget.record(failure.is_none(), &self.limits);
        if action == Action::MoveAhead {
            match failure {
                Some(_) => self.map.bump(before.ahead()),
                None => self.map.visit(pose.cell),
            }
        }
        self.log.push(LowLevelRecord {
            pose_before: before,
            action,
            failure: failure.clone(),
        });
        if failure.is_none() {
            self.obs = self.env.observe()?;
            self.map.update(&self.obs);
            self.sink.frame(&self.obs)?;
        }
        Ok(match failure {
            None => Acted::Ok,
            Some(f) => Acted::Failed(f),
        })
    }

    /// Execute one high-level step.
    pub fn execute(&mut self, step: &PlanStep) -> anyhow::Result<Result<(), StepFailure>> {
        match step.action {
            StepAction::Navigation => {
                self.recent_put = None;
                self.last_opened = None;
                let others = self.other_than_used(&step.object);
                // A placed object is a place to go to as any other: the plan may slice it or
                // put something into it there (a pickup of its class leaves it alone).
                let done = self.navigate_to(&step.object, &HashSet::new(), &others, true)?;
                let kind = mask::frame_class(&step.object);
                let reached = self.nearest_of(&kind).map(|(_, id)| id);
                self.last_nav = Some((kind, reached));
                Ok(done)
            }
            StepAction::PutObject => match &step.receptacle {
                Some(r) => self.interact(step, r),
                None => Ok(Err(StepFailure::Invalid(step.to_string()))),
            },
            _ => self.interact(step, &step.object),
        }
    }

    /// The start look-around the planner's scene tokens were trained on: four quarter turns at
    /// the start horizon, four more 30° higher, then back to the start horizon.
    pub fn look_around(&mut self) -> anyhow::Result<()> {
        let start = self.obs.pose.horizon_deg;
        for round in 0..2 {
            for _ in 0..4 {
                if let Acted::OutOfBudget = self.act(Action::RotateRight)? {
                    return Ok(());
                }
            }
            if round == 0 {
                for _ in 0..2 {
                    if self.obs.pose.horizon_deg - 15 >= HORIZON_MIN_DEG {
                        self.act(Action::LookUp)?;
                    }
                }
            }
        }
        while self.obs.pose.horizon_deg < start {
            match self.act(Action::LookDown)? {
                Acted::Ok => {}
                _ => break,
            }
        }
        Ok(())
    }
}
