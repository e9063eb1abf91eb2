//! An HLSM-style low-level controller (docs/controller.md): it turns one high-level step into
//! low-level actions using only what the agent has observed — an obstacle map from depth and
//! bumps, where classes were seen, and the segmentation of the current frame.
//!
//! Navigation picks a standing pose near the target class from which it is in reach and in
//! view, walks the shortest known path (re-planned after every action), explores frontiers with
//! look-arounds while the class is unseen, and tilts the camera onto the target. Interactions
//! take the class's mask from the segmentation and resolve it to an object by IoU; a failed
//! interaction is retried from another standing pose.

pub mod map;
pub mod mask;
pub mod path;

use std::collections::HashSet;

use envs::alfred::{Budget, Limits, PlanStep};
use envs::geometry::{Cell, Pose, GRID_M, HORIZON_MAX_DEG, HORIZON_MIN_DEG};
use envs::{Action, ActionFailure, Env, ObjectId, Observation, StepOutcome};
use serde::{Deserialize, Serialize};

use map::KnownMap;
use path::{heading_towards, shortest_path};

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
/// Look-arounds while exploring are more than this many cells apart.
const LOOK_SPACING: i32 = 3;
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
    /// Objects this agent has put down, and the last one since the last navigation: a pickup
    /// right after a put (cooling, heating, rinsing) takes that object back, any other pickup
    /// leaves placed objects alone (the second object of a pair).
    placed: Vec<ObjectId>,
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
            placed: Vec::new(),
            recent_put: None,
            held: None,
            last_target: None,
            last_opened: None,
            put_into: Vec::new(),
            last_nav: None,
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
        match step.action.as_str() {
            "Navigation" => {
                self.recent_put = None;
                self.last_opened = None;
                let others = self.other_than_used(&step.object);
                let done = self.navigate_excluding(&step.object, &HashSet::new(), &others)?;
                let kind = mask::frame_class(&step.object);
                let reached = self.nearest_of(&kind).map(|(_, id)| id);
                self.last_nav = Some((kind, reached));
                Ok(done)
            }
            "PickupObject" | "OpenObject" | "CloseObject" | "ToggleObjectOn"
            | "ToggleObjectOff" | "SliceObject" => self.interact(step, &step.object),
            "PutObject" => match &step.receptacle {
                Some(r) => self.interact(step, r),
                None => Ok(Err(StepFailure::Invalid(step.to_string()))),
            },
            _ => Ok(Err(StepFailure::Invalid(step.to_string()))),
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

    /// The heading from which `cell` is a standing cell for the nearest target point under
    /// `tier` (0: close and head-on, 1: within reach and roughly ahead).
    fn stand_heading(cell: Cell, targets: &[[f64; 3]], tier: usize) -> Option<u8> {
        let (x, z) = (f64::from(cell.0) * GRID_M, f64::from(cell.1) * GRID_M);
        let p = targets.iter().min_by(|a, b| {
            let d = |p: &[f64; 3]| (p[0] - x).hypot(p[2] - z);
            d(a).total_cmp(&d(b))
        })?;
        let (dx, dz) = (p[0] - x, p[2] - z);
        let d = dx.hypot(dz);
        let h = heading_towards(dx, dz);
        // Angle between the heading and the target direction.
        let off =
            (dx.atan2(dz).to_degrees() - f64::from(h) * 90.0 + 540.0).rem_euclid(360.0) - 180.0;
        let (max_d, max_off) = if tier == 0 {
            (1.0, 30.0)
        } else {
            (STAND_MAX_M, 45.0)
        };
        (d >= STAND_MIN_M && d <= max_d && off.abs() <= max_off).then_some(h)
    }

    /// Walk to a pose near `class` that faces it, then tilt onto it.
    pub fn navigate(
        &mut self,
        class: &str,
        avoid: &HashSet<Cell>,
    ) -> anyhow::Result<Result<(), StepFailure>> {
        self.navigate_excluding(class, avoid, &[])
    }

    /// [`Body::navigate`], leaving `also` out of the targets.
    fn navigate_excluding(
        &mut self,
        class: &str,
        avoid: &HashSet<Cell>,
        also: &[ObjectId],
    ) -> anyhow::Result<Result<(), StepFailure>> {
        let class = mask::frame_class(class);
        for _ in 0..NAV_BUDGET {
            // Placed objects are done with, unless just put down to be taken back.
            let exclude: Vec<ObjectId> = self
                .placed
                .iter()
                .filter(|p| Some(*p) != self.recent_put.as_ref())
                .chain(also)
                .cloned()
                .collect();
            let targets: Vec<[f64; 3]> = self
                .map
                .class_points(&class, &exclude)
                .into_iter()
                .take(40)
                .collect();
            let map = &self.map;
            let path = (0..2).find_map(|tier| {
                if targets.is_empty() {
                    return None;
                }
                shortest_path(
                    &self.obs.pose,
                    |c| map.traversable(c),
                    |(c, h)| {
                        !avoid.contains(&c)
                            && map.traversable(c)
                            && Self::stand_heading(c, &targets, tier) == Some(h)
                    },
                    SEARCH_STATES,
                )
            });
            let action = match path {
                Some(p) if p.is_empty() => return self.aim(&targets).map(Ok),
                Some(p) => p[0].clone(),
                // Explore first; with nothing left to explore, walk towards what was seen.
                None => match self.explore_action()? {
                    Some(a) => a,
                    None => match self.approach_action(&targets, avoid) {
                        Some(a) => a,
                        None => return Ok(Err(StepFailure::NotFound(class))),
                    },
                },
            };
            if let Acted::OutOfBudget = self.act(action)? {
                return Ok(Err(StepFailure::OutOfBudget));
            }
        }
        Ok(Err(StepFailure::NotFound(class)))
    }

    /// Seen, no standing pose known, nothing left to explore: the first action towards the
    /// nearest known cell at least a cell closer to the target (the floor around it gets seen
    /// on the way).
    fn approach_action(&self, targets: &[[f64; 3]], avoid: &HashSet<Cell>) -> Option<Action> {
        let distance = |c: Cell| {
            let (x, z) = (f64::from(c.0) * GRID_M, f64::from(c.1) * GRID_M);
            targets
                .iter()
                .map(|p| (p[0] - x).hypot(p[2] - z))
                .fold(f64::INFINITY, f64::min)
        };
        let now = distance(self.obs.pose.cell);
        let map = &self.map;
        shortest_path(
            &self.obs.pose,
            |c| map.traversable(c),
            |(c, _)| !avoid.contains(&c) && distance(c) <= now - GRID_M,
            SEARCH_STATES,
        )
        .and_then(|p| p.into_iter().next())
    }

    /// The next exploring action: look around where we stand (once per cell), else walk to
    /// the nearest frontier not yet looked around from; `None` when nothing is left.
    fn explore_action(&mut self) -> anyhow::Result<Option<Action>> {
        let here = self.obs.pose.cell;
        let near_looked = self
            .looked
            .iter()
            .any(|l| (l.0 - here.0).abs().max((l.1 - here.1).abs()) <= LOOK_SPACING);
        if !near_looked {
            // Level the camera first so walls and tables come into view, then turn.
            if self.obs.pose.horizon_deg > 15 {
                return Ok(Some(Action::LookUp));
            }
            self.looked.insert(here);
            for _ in 0..3 {
                if let Acted::OutOfBudget = self.act(Action::RotateRight)? {
                    return Ok(None);
                }
            }
            return Ok(Some(Action::RotateRight));
        }
        // Frontiers away from where we already looked around; failing those, any known cell
        // away from them (a look-around there may still see new things).
        let far = |c: &Cell| {
            self.looked
                .iter()
                .all(|l| (l.0 - c.0).abs().max((l.1 - c.1).abs()) > LOOK_SPACING)
        };
        let mut frontiers: HashSet<Cell> = self
            .map
            .frontiers()
            .into_iter()
            .filter(|c| far(c))
            .collect();
        if frontiers.is_empty() {
            frontiers = self
                .map
                .known_traversable()
                .into_iter()
                .filter(|c| far(c))
                .collect();
        }
        if frontiers.is_empty() {
            return Ok(None);
        }
        let map = &self.map;
        let path = shortest_path(
            &self.obs.pose,
            |c| map.traversable(c),
            |(c, _)| frontiers.contains(&c),
            SEARCH_STATES,
        );
        Ok(match path {
            Some(p) if !p.is_empty() => Some(p[0].clone()),
            // At a frontier already (it was looked from) or none reachable.
            _ => None,
        })
    }

    /// Tilt the camera towards the nearest target point.
    fn aim(&mut self, targets: &[[f64; 3]]) -> anyhow::Result<()> {
        let cam = self.obs.camera.position;
        let Some(p) = targets.iter().min_by(|a, b| {
            let d = |p: &[f64; 3]| (p[0] - cam.x).hypot(p[2] - cam.z);
            d(a).total_cmp(&d(b))
        }) else {
            return Ok(());
        };
        let dh = (p[0] - cam.x).hypot(p[2] - cam.z).max(0.05);
        let want = (cam.y - p[1]).atan2(dh).to_degrees();
        let want = ((want / 15.0).round() as i32 * 15).clamp(HORIZON_MIN_DEG, HORIZON_MAX_DEG);
        for _ in 0..8 {
            let h = self.obs.pose.horizon_deg;
            let a = match want.cmp(&h) {
                std::cmp::Ordering::Greater => Action::LookDown,
                std::cmp::Ordering::Less => Action::LookUp,
                std::cmp::Ordering::Equal => break,
            };
            match self.act(a)? {
                Acted::Ok => {}
                _ => break,
            }
        }
        Ok(())
    }

    /// The low-level action of an interaction step on `object`.
    fn action_for(step: &PlanStep, object: ObjectId) -> Option<Action> {
        Some(match step.action.as_str() {
            "PickupObject" => Action::Pickup(object),
            "PutObject" => Action::Put(object),
            "OpenObject" => Action::Open(object),
            "CloseObject" => Action::Close(object),
            "ToggleObjectOn" => Action::ToggleOn(object),
            "ToggleObjectOff" => Action::ToggleOff(object),
            "SliceObject" => Action::Slice(object),
            _ => return None,
        })
    }

    /// Find `class` in view (tilting if needed), resolve its mask and act; on refusal try the
    /// next object, then another standing pose.
    fn interact(
        &mut self,
        step: &PlanStep,
        class: &str,
    ) -> anyhow::Result<Result<(), StepFailure>> {
        let mut avoid: HashSet<Cell> = HashSet::new();
        // Stays empty until some object of the class is acted on.
        let mut last = String::new();
        for attempt in 0..POSE_TRIES {
            if attempt > 0 {
                avoid.insert(self.obs.pose.cell);
                match self.navigate(class, &avoid)? {
                    Ok(()) => {}
                    Err(StepFailure::OutOfBudget) => return Ok(Err(StepFailure::OutOfBudget)),
                    Err(_) => break,
                }
            }
            // Picking up again what was just put (washed, heated, cooled): look for that one
            // before settling for another of its class.
            if let Some(put) = self.recent_put.clone().filter(|p| {
                attempt == 0
                    && step.action == "PickupObject"
                    && p.object_type().eq_ignore_ascii_case(class)
            }) {
                self.tilt_until(|o| shows(o, &put))?;
            }
            // A second put into a class goes into the same receptacle: tilt onto it, or walk
            // to where it shows.
            if let Some((used, pose)) = self.used_of(class).filter(|_| step.action == "PutObject") {
                if !self.tilt_until(|o| shows(o, &used))? {
                    if let Acted::OutOfBudget = self.return_to(&pose)? {
                        return Ok(Err(StepFailure::OutOfBudget));
                    }
                }
            }
            if !self.bring_into_view(class)? {
                continue;
            }
            if let Some(done) = self.try_objects(step, class, &mut last)? {
                return Ok(done);
            }
        }
        if step.action == "PickupObject" {
            if let Some(done) = self.search_containers(step, class, &mut last)? {
                return Ok(done);
            }
            if let Some(done) = self.search_surfaces(step, class, &mut last)? {
                return Ok(done);
            }
        }
        Ok(Err(if last.is_empty() {
            StepFailure::Unseen(class.to_string())
        } else {
            StepFailure::Refused(last)
        }))
    }

    /// Act on the best two visible candidates; `None` when both were refused.
    fn try_objects(
        &mut self,
        step: &PlanStep,
        class: &str,
        last: &mut String,
    ) -> anyhow::Result<Option<Result<(), StepFailure>>> {
        let ranked = self.candidates(step, class);
        for object in ranked.into_iter().take(2) {
            let Some(action) = Self::action_for(step, object.clone()) else {
                return Ok(Some(Err(StepFailure::Invalid(step.to_string()))));
            };
            match self.act(action)? {
                Acted::Ok => {
                    self.last_target = Some(object.clone());
                    match step.action.as_str() {
                        "PickupObject" => {
                            self.map.forget(&object);
                            self.held = Some(object);
                            self.last_opened = None;
                        }
                        "PutObject" => {
                            self.put_into.push((object.clone(), self.obs.pose));
                            if let Some(h) = self.held.take() {
                                self.placed.push(h.clone());
                                self.recent_put = Some(h);
                            }
                        }
                        "OpenObject" => self.last_opened = Some(object),
                        _ => {}
                    }
                    return Ok(Some(Ok(())));
                }
                // Already open, closed, on or off: the step's intent holds.
                Acted::Failed(ActionFailure::AlreadyInState { .. }) => return Ok(Some(Ok(()))),
                Acted::Failed(f) => *last = f.to_string(),
                Acted::OutOfBudget => return Ok(Some(Err(StepFailure::OutOfBudget))),
            }
        }
        Ok(None)
    }

    /// The object to pick up was not in the container just opened: close it and open the
    /// other known containers of its class, nearest first, until the object shows.
    fn search_containers(
        &mut self,
        step: &PlanStep,
        class: &str,
        last: &mut String,
    ) -> anyhow::Result<Option<Result<(), StepFailure>>> {
        let Some(first) = self.last_opened.clone() else {
            return Ok(None);
        };
        let kind = first.object_type().to_string();
        let anchor = self.map.object_position(&first);
        let mut tried = vec![first];
        for _ in 0..CONTAINER_TRIES {
            // Close the empty one so the plan's later CloseObject finds the right one open.
            if let Some(open) = tried.last().cloned() {
                if self.sees_instance(&open) {
                    if let Acted::OutOfBudget = self.act(Action::Close(open))? {
                        return Ok(Some(Err(StepFailure::OutOfBudget)));
                    }
                }
            }
            let known = self.map.objects_of(&kind);
            let mut others: Vec<(f64, ObjectId)> = known
                .iter()
                .filter(|id| !tried.contains(id))
                .cloned()
                .map(|id| {
                    let d = match (anchor, self.map.object_position(&id)) {
                        (Some(a), Some(p)) => (p[0] - a[0]).hypot(p[2] - a[2]),
                        _ => f64::INFINITY,
                    };
                    (d, id)
                })
                .collect();
            others.sort_by(|a, b| a.0.total_cmp(&b.0).then_with(|| a.1.cmp(&b.1)));
            let Some((_, next)) = others.into_iter().next() else {
                break;
            };
            tried.push(next.clone());
            let rest: Vec<ObjectId> = known.into_iter().filter(|id| id != &next).collect();
            match self.navigate_excluding(&kind, &HashSet::new(), &rest)? {
                Ok(()) => {}
                Err(StepFailure::OutOfBudget) => return Ok(Some(Err(StepFailure::OutOfBudget))),
                Err(_) => continue,
            }
            if !self.sees_instance(&next) && !self.bring_into_view(&kind)? {
                continue;
            }
            match self.act(Action::Open(next.clone()))? {
                // Open already (the agent's own earlier search, say): look inside all the same.
                Acted::Ok | Acted::Failed(ActionFailure::AlreadyInState { .. }) => {
                    self.last_target = Some(next.clone());
                    self.last_opened = Some(next);
                }
                // A container that will not open says nothing of where the object is.
                Acted::Failed(_) => continue,
                Acted::OutOfBudget => return Ok(Some(Err(StepFailure::OutOfBudget))),
            }
            if self.bring_into_view(class)? {
                if let Some(done) = self.try_objects(step, class, last)? {
                    return Ok(Some(done));
                }
            }
        }
        Ok(None)
    }

    /// The object to pick up never showed where the last Navigation led: walk to the other
    /// known objects of that class, nearest first, and look for it on each.
    fn search_surfaces(
        &mut self,
        step: &PlanStep,
        class: &str,
        last: &mut String,
    ) -> anyhow::Result<Option<Result<(), StepFailure>>> {
        let Some((kind, reached)) = self
            .last_nav
            .clone()
            .filter(|(k, _)| !k.eq_ignore_ascii_case(class))
        else {
            return Ok(None);
        };
        let known = self.map.objects_of(&kind);
        let mut tried: Vec<ObjectId> = reached.into_iter().collect();
        for _ in 0..SURFACE_TRIES {
            let Some(next) = self
                .by_distance(&known)
                .into_iter()
                .map(|(_, id)| id)
                .find(|id| !tried.contains(id))
            else {
                break;
            };
            tried.push(next.clone());
            let rest: Vec<ObjectId> = known.iter().filter(|id| **id != next).cloned().collect();
            match self.navigate_excluding(&kind, &HashSet::new(), &rest)? {
                Ok(()) => {}
                Err(StepFailure::OutOfBudget) => return Ok(Some(Err(StepFailure::OutOfBudget))),
                Err(_) => continue,
            }
            if self.bring_into_view(class)? {
                if let Some(done) = self.try_objects(step, class, last)? {
                    return Ok(Some(done));
                }
            }
        }
        Ok(None)
    }

    /// `ids` with a known position, nearest to the camera first.
    fn by_distance(&self, ids: &[ObjectId]) -> Vec<(f64, ObjectId)> {
        let here = self.obs.camera.position;
        let mut v: Vec<(f64, ObjectId)> = ids
            .iter()
            .filter_map(|id| {
                let p = self.map.object_position(id)?;
                Some(((p[0] - here.x).hypot(p[2] - here.z), id.clone()))
            })
            .collect();
        v.sort_by(|a, b| a.0.total_cmp(&b.0).then_with(|| a.1.cmp(&b.1)));
        v
    }

    /// The known object of `class` nearest to the camera.
    fn nearest_of(&self, class: &str) -> Option<(f64, ObjectId)> {
        self.by_distance(&self.map.objects_of(class))
            .into_iter()
            .next()
    }

    /// Whether `id` shows in the current frame.
    fn sees_instance(&self, id: &ObjectId) -> bool {
        shows(&self.obs, id)
    }

    /// The objects an interaction on `class` tries, best first: the mask's IoU ranking; for a
    /// pickup, every visible one with the just-put object first and other placed ones left out;
    /// otherwise, once there is a last target, every visible one nearest to it first.
    fn candidates(&self, step: &PlanStep, class: &str) -> Vec<ObjectId> {
        let mut ranked: Vec<ObjectId> =
            mask::resolve(&self.obs, &mask::class_mask(&self.obs, class))
                .into_iter()
                .map(|r| r.0)
                .collect();
        let add_visible = |ranked: &mut Vec<ObjectId>| {
            for (id, _) in mask::class_instances(&self.obs, class) {
                if !ranked.contains(&id) {
                    ranked.push(id);
                }
            }
        };
        if step.action == "PickupObject" {
            add_visible(&mut ranked);
            let recent = self.recent_put.as_ref();
            ranked.retain(|id| Some(id) == recent || !self.placed.contains(id));
            // Or the receptacle it was put into (a pot with the sponge just put in it, beside
            // another pot in the fridge).
            let kind = mask::frame_class(class);
            let holder = self
                .put_into
                .last()
                .map(|(r, _)| r)
                .filter(|r| r.object_type().eq_ignore_ascii_case(&kind));
            let first = recent
                .filter(|r| ranked.contains(r))
                .or(holder.filter(|r| ranked.contains(r)));
            if let Some(r) = first {
                ranked.retain(|id| id != r);
                ranked.insert(0, r.clone());
            }
        } else if let Some(anchor) = self
            .last_target
            .as_ref()
            .and_then(|t| self.map.object_position(t))
        {
            add_visible(&mut ranked);
            let d = |id: &ObjectId| {
                self.map.object_position(id).map_or(f64::INFINITY, |p| {
                    (p[0] - anchor[0]).hypot(p[2] - anchor[2])
                })
            };
            // Stable: IoU order breaks ties.
            ranked.sort_by(|a, b| d(a).total_cmp(&d(b)));
        }
        if step.action == "PutObject" {
            add_visible(&mut ranked);
            if let Some((used, _)) = self.put_into.iter().rev().find(|(r, _)| ranked.contains(r)) {
                let used = used.clone();
                ranked.retain(|id| id != &used);
                ranked.insert(0, used);
            }
        }
        ranked
    }

    /// The other known objects of `class` when this agent already put something into one of
    /// that class and knows where it is: the ones a Navigation leaves out.
    fn other_than_used(&self, class: &str) -> Vec<ObjectId> {
        let Some((used, _)) = self.used_of(class) else {
            return Vec::new();
        };
        self.map
            .objects_of(&mask::frame_class(class))
            .into_iter()
            .filter(|id| *id != used)
            .collect()
    }

    /// The last receptacle of `class` this agent put something into, if it knows where it is,
    /// and the pose it put from.
    fn used_of(&self, class: &str) -> Option<(ObjectId, Pose)> {
        let kind = mask::frame_class(class);
        self.put_into
            .iter()
            .rev()
            .find(|(r, _)| {
                r.object_type().eq_ignore_ascii_case(&kind) && self.map.object_position(r).is_some()
            })
            .cloned()
    }

    /// Walk back to `pose` (cell and heading) and look as it looked.
    fn return_to(&mut self, pose: &Pose) -> anyhow::Result<Acted> {
        for _ in 0..NAV_BUDGET {
            let map = &self.map;
            let goal = (pose.cell, pose.heading);
            let Some(path) = shortest_path(
                &self.obs.pose,
                |c| map.traversable(c),
                |s| s == goal,
                SEARCH_STATES,
            ) else {
                return Ok(Acted::Ok);
            };
            let Some(a) = path.into_iter().next() else {
                break;
            };
            if let Acted::OutOfBudget = self.act(a)? {
                return Ok(Acted::OutOfBudget);
            }
        }
        while self.obs.pose.horizon_deg != pose.horizon_deg {
            let a = if pose.horizon_deg > self.obs.pose.horizon_deg {
                Action::LookDown
            } else {
                Action::LookUp
            };
            match self.act(a)? {
                Acted::Ok => {}
                other => return Ok(other),
            }
        }
        Ok(Acted::Ok)
    }

    /// Tilt through the horizons until `class` shows in the segmentation.
    fn bring_into_view(&mut self, class: &str) -> anyhow::Result<bool> {
        self.tilt_until(|o| !mask::class_mask(o, class).is_empty())
    }

    /// Tilt through the horizons until `sees` holds for the frame.
    fn tilt_until(&mut self, sees: impl Fn(&Observation) -> bool) -> anyhow::Result<bool> {
        if sees(&self.obs) {
            return Ok(true);
        }
        for a in [
            Action::LookDown,
            Action::LookDown,
            Action::LookUp,
            Action::LookUp,
            Action::LookUp,
            Action::LookUp,
        ] {
            let h = self.obs.pose.horizon_deg;
            let blocked = match a {
                Action::LookDown => h + 15 > HORIZON_MAX_DEG,
                _ => h - 15 < HORIZON_MIN_DEG,
            };
            if blocked {
                continue;
            }
            if let Acted::OutOfBudget = self.act(a)? {
                return Ok(false);
            }
            if sees(&self.obs) {
                return Ok(true);
            }
        }
        Ok(false)
    }
}

/// Whether `id` shows in the frame's segmentation.
fn shows(obs: &Observation, id: &ObjectId) -> bool {
    obs.instances.iter().enumerate().any(|(i, inst)| {
        inst.object.as_ref() == Some(id) && obs.frame.instance.contains(&(i as u32))
    })
}
