//! Interacting: the step's object found by class in the segmentation and resolved by IoU,
//! the candidates tried from other standing poses, the receptacle surveyed, containers opened
//! and surfaces walked to when it is nowhere in view, and the camera tilted onto where the map
//! saw it (through every horizon only in a container just opened).

use std::collections::HashSet;

use envs::alfred::{PlanStep, StepAction};
use envs::geometry::{Cell, Pose, GRID_M, HORIZON_MAX_DEG, HORIZON_MIN_DEG};
use envs::{Action, ActionFailure, Env, ObjectId, Observation};

use super::path::{off_heading_deg, shortest_path};
use super::pose::{ranked_poses, ActPose, Eye};
use super::{mask, Acted, Body, FrameSink, StepFailure};
use super::{CONTAINER_TRIES, NAV_BUDGET, POSE_TRIES, SEARCH_STATES, SURFACE_TRIES};
use super::{STAND_MIN_M, SURVEY_HALF_ANGLE_DEG, SURVEY_POSES, SURVEY_REACH_M};

/// What one way of doing a step came to: trying the objects in view, opening the other
/// containers, walking to the other surfaces.
#[must_use]
pub(super) enum Attempt {
    /// The step is done.
    Done,
    /// The step failed, and no other way is worth trying (out of budget, not executable).
    Failed(StepFailure),
    /// Nothing was acted on this way, or all of it refused: the next way may still do it.
    Untried,
}

impl Attempt {
    /// The step's outcome, once this way decided it.
    fn outcome(self) -> Option<Result<(), StepFailure>> {
        match self {
            Attempt::Done => Some(Ok(())),
            Attempt::Failed(f) => Some(Err(f)),
            Attempt::Untried => None,
        }
    }
}

impl<E: Env + ?Sized, S: FrameSink> Body<'_, E, S> {
    /// Find `class` in view (tilting if needed), resolve its mask and act; on refusal try the
    /// next object, then another standing pose.
    pub(super) fn interact(
        &mut self,
        step: &PlanStep,
        class: &str,
    ) -> anyhow::Result<Result<(), StepFailure>> {
        let mut avoid: HashSet<Cell> = HashSet::new();
        // The poses acted from so far: a retry goes to the next best.
        let mut tried: HashSet<ActPose> = HashSet::new();
        self.last_refused = None;
        // Stays empty until some object of the class is acted on.
        let mut last = String::new();
        for attempt in 0..POSE_TRIES {
            // Never seen at all: look around the receptacle the plan led to before walking
            // anywhere else.
            if attempt == 1 && step.is(StepAction::PickupObject) && !self.map.has_seen(class) {
                if let Some(outcome) = self.survey(step, class, &mut last)?.outcome() {
                    return Ok(outcome);
                }
            }
            let placed_target = self
                .placed_of(class)
                .filter(|_| step.is(StepAction::SliceObject));
            // Slicing what this agent put into a container: from where it put it, it showed.
            if let Some(target) = placed_target.clone().filter(|_| attempt == 0) {
                if !self.tilt_until(|o| shows(o, &target))? {
                    if let Some(pose) = self.put_pose_of(&target) {
                        if let Acted::OutOfBudget = self.return_to(&pose)? {
                            return Ok(Err(StepFailure::OutOfBudget));
                        }
                        self.tilt_until(|o| shows(o, &target))?;
                    }
                }
            }
            if attempt > 0 {
                avoid.insert(self.obs.pose.cell);
                tried.insert(self.act_pose());
                // The best pose not tried yet for what the map has seen of the target.
                if let Some(pose) = self.pose_for(step, class, placed_target.as_ref(), &tried) {
                    tried.insert(pose);
                    if let Acted::OutOfBudget = self.go_to(pose)? {
                        return Ok(Err(StepFailure::OutOfBudget));
                    }
                    if self.bring_into_view(class)? {
                        if let Some(outcome) = self.try_objects(step, class, &mut last)?.outcome() {
                            return Ok(outcome);
                        }
                        continue;
                    }
                }
                let walked = match &placed_target {
                    Some(target) => {
                        let others: Vec<ObjectId> = self
                            .map
                            .objects_of(&mask::frame_class(class))
                            .into_iter()
                            .filter(|id| id != target)
                            .collect();
                        self.navigate_to(class, &avoid, &others, true)?
                    }
                    None => self.navigate(class, &avoid)?,
                };
                match walked {
                    Ok(()) => {}
                    Err(StepFailure::OutOfBudget) => return Ok(Err(StepFailure::OutOfBudget)),
                    Err(_) => break,
                }
            }
            // Picking up again what was just put (washed, heated, cooled): look for that one
            // before settling for another of its class.
            if let Some(put) = self.recent_put.clone().filter(|p| {
                attempt == 0
                    && step.is(StepAction::PickupObject)
                    && p.object_type().eq_ignore_ascii_case(class)
            }) {
                self.tilt_until(|o| shows(o, &put))?;
            }
            // A second put into a class goes into the same receptacle: tilt onto it, or walk
            // to where it shows.
            if let Some((used, pose)) = self
                .used_of(class)
                .filter(|_| step.is(StepAction::PutObject))
            {
                if !self.tilt_until(|o| shows(o, &used))? {
                    if let Acted::OutOfBudget = self.return_to(&pose)? {
                        return Ok(Err(StepFailure::OutOfBudget));
                    }
                }
            }
            let remembered = self
                .remembered(class)
                .filter(|_| step.is(StepAction::PickupObject));
            // Taken back from where it was put from, looking as then (the tilts above may
            // have left the camera elsewhere).
            if let Some(pose) = remembered.as_ref().and_then(|r| self.put_pose_of(r)) {
                if let Acted::OutOfBudget = self.return_to(&pose)? {
                    return Ok(Err(StepFailure::OutOfBudget));
                }
            }
            if remembered.is_none() && !self.bring_into_view(class)? {
                continue;
            }
            if let Some(outcome) = self.try_objects(step, class, &mut last)?.outcome() {
                return Ok(outcome);
            }
        }
        if step.is(StepAction::PickupObject) {
            if let Some(outcome) = self.search_containers(step, class, &mut last)?.outcome() {
                return Ok(outcome);
            }
            if let Some(outcome) = self.search_surfaces(step, class, &mut last)?.outcome() {
                return Ok(outcome);
            }
        }
        Ok(Err(if last.is_empty() {
            StepFailure::Unseen(class.to_string())
        } else {
            StepFailure::Refused(last)
        }))
    }

    /// Act on the best two visible candidates; untried when both were refused.
    pub(super) fn try_objects(
        &mut self,
        step: &PlanStep,
        class: &str,
        last: &mut String,
    ) -> anyhow::Result<Attempt> {
        let ranked = self.candidates(step, class);
        for object in ranked.into_iter().take(2) {
            let Some(action) = step.action.on(object.clone()) else {
                return Ok(Attempt::Failed(StepFailure::Invalid(step.to_string())));
            };
            let mut acted = self.act(action.clone())?;
            // A put refused by a closed one of the class (the plan opened another): open this
            // one and put again.
            if let Acted::Failed(ActionFailure::ReceptacleClosed { .. }) = acted {
                if let Acted::Ok = self.act(Action::Open(object.clone()))? {
                    self.last_opened = Some(object.clone());
                    acted = self.act(action)?;
                }
            }
            match acted {
                Acted::Ok => {
                    self.last_target = Some(object.clone());
                    match step.action {
                        StepAction::PickupObject => {
                            self.map.forget(&object);
                            self.held = Some(object);
                            self.last_opened = None;
                        }
                        StepAction::PutObject => {
                            self.put_into.push((object.clone(), self.obs.pose));
                            if let Some(h) = self.held.take() {
                                self.placed.push((h.clone(), object.clone()));
                                self.recent_put = Some(h);
                            }
                        }
                        StepAction::OpenObject => self.last_opened = Some(object),
                        _ => {}
                    }
                    return Ok(Attempt::Done);
                }
                // Already open, closed, on or off: the step's intent holds.
                Acted::Failed(ActionFailure::AlreadyInState { .. }) => return Ok(Attempt::Done),
                Acted::Failed(f) => {
                    if let ActionFailure::NotVisible { object } = &f {
                        self.last_refused = Some(object.clone());
                    }
                    *last = f.to_string();
                }
                Acted::OutOfBudget => return Ok(Attempt::Failed(StepFailure::OutOfBudget)),
            }
        }
        Ok(Attempt::Untried)
    }

    /// The object to pick up was not in the container just opened: close it and open the
    /// other known containers of its class, nearest first, until the object shows.
    pub(super) fn search_containers(
        &mut self,
        step: &PlanStep,
        class: &str,
        last: &mut String,
    ) -> anyhow::Result<Attempt> {
        let Some(first) = self.last_opened.clone() else {
            return Ok(Attempt::Untried);
        };
        let kind = first.object_type().to_string();
        let anchor = self.map.object_position(&first);
        let mut tried = vec![first];
        for _ in 0..CONTAINER_TRIES {
            // Close the empty one so the plan's later CloseObject finds the right one open.
            if let Some(open) = tried.last().cloned() {
                if self.sees_instance(&open) {
                    if let Acted::OutOfBudget = self.act(Action::Close(open))? {
                        return Ok(Attempt::Failed(StepFailure::OutOfBudget));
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
            match self.navigate_to(&kind, &HashSet::new(), &rest, false)? {
                Ok(()) => {}
                Err(StepFailure::OutOfBudget) => {
                    return Ok(Attempt::Failed(StepFailure::OutOfBudget))
                }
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
                Acted::OutOfBudget => return Ok(Attempt::Failed(StepFailure::OutOfBudget)),
            }
            if self.bring_into_view(class)? {
                let tried = self.try_objects(step, class, last)?;
                if !matches!(tried, Attempt::Untried) {
                    return Ok(tried);
                }
            }
        }
        Ok(Attempt::Untried)
    }

    /// The object to pick up was never seen, and the last Navigation reached a receptacle of
    /// another class: walk around that receptacle, each time to the nearest pose that faces a
    /// part of it no pose so far faced, tilted onto that part, until the object shows.
    pub(super) fn survey(
        &mut self,
        step: &PlanStep,
        class: &str,
        last: &mut String,
    ) -> anyhow::Result<Attempt> {
        let Some((_, Some(reached))) = self.last_nav_elsewhere(class) else {
            return Ok(Attempt::Untried);
        };
        let points = self.map.object_points(&reached);
        let mut covered = vec![false; points.len()];
        cover(
            &mut covered,
            &points,
            self.obs.pose.cell,
            self.obs.pose.heading,
        );
        for _ in 0..SURVEY_POSES {
            let mut arrived = false;
            for _ in 0..NAV_BUDGET {
                if self.map.has_seen(class) {
                    // Seen, perhaps from afar: act on it here if it is in view, else leave
                    // the walk to it to the navigation.
                    let cam = self.obs.camera.position;
                    let near = self
                        .map
                        .class_points(class, &[])
                        .iter()
                        .any(|p| (p[0] - cam.x).hypot(p[2] - cam.z) <= SURVEY_REACH_M);
                    if !near || !self.bring_into_view(class)? {
                        return Ok(Attempt::Untried);
                    }
                    return self.try_objects(step, class, last);
                }
                let map = &self.map;
                let path = shortest_path(
                    &self.obs.pose,
                    |c| map.traversable(c),
                    |(c, h)| {
                        map.traversable(c)
                            && points
                                .iter()
                                .zip(&covered)
                                .any(|(p, done)| !done && covers(c, h, p))
                    },
                    SEARCH_STATES,
                );
                match path {
                    None => return Ok(Attempt::Untried),
                    Some(p) if p.is_empty() => {
                        arrived = true;
                        break;
                    }
                    Some(p) => {
                        if let Acted::OutOfBudget = self.act(p[0].clone())? {
                            return Ok(Attempt::Failed(StepFailure::OutOfBudget));
                        }
                    }
                }
            }
            if !arrived {
                return Ok(Attempt::Untried);
            }
            let (cell, heading) = (self.obs.pose.cell, self.obs.pose.heading);
            let facing: Vec<[f64; 3]> = points
                .iter()
                .zip(&covered)
                .filter(|(p, done)| !**done && covers(cell, heading, p))
                .map(|(p, _)| *p)
                .collect();
            cover(&mut covered, &points, cell, heading);
            // Tilted onto the part faced (no sweep through every horizon: the next pose is
            // cheaper than the sweep).
            if mask::class_mask(&self.obs, class).is_empty() && !facing.is_empty() {
                self.aim(&facing)?;
            }
            if !mask::class_mask(&self.obs, class).is_empty() {
                return self.try_objects(step, class, last);
            }
        }
        Ok(Attempt::Untried)
    }

    /// The object to pick up never showed where the last Navigation led: walk to the other
    /// known objects of that class, nearest first, and look for it on each.
    pub(super) fn search_surfaces(
        &mut self,
        step: &PlanStep,
        class: &str,
        last: &mut String,
    ) -> anyhow::Result<Attempt> {
        let Some((kind, reached)) = self.last_nav_elsewhere(class) else {
            return Ok(Attempt::Untried);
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
            match self.navigate_to(&kind, &HashSet::new(), &rest, false)? {
                Ok(()) => {}
                Err(StepFailure::OutOfBudget) => {
                    return Ok(Attempt::Failed(StepFailure::OutOfBudget))
                }
                Err(_) => continue,
            }
            if self.bring_into_view(class)? {
                let tried = self.try_objects(step, class, last)?;
                if !matches!(tried, Attempt::Untried) {
                    return Ok(tried);
                }
            }
        }
        Ok(Attempt::Untried)
    }

    /// The last Navigation's class and the object of it reached, when that class is not
    /// `class` (the step's object was looked for on something else).
    fn last_nav_elsewhere(&self, class: &str) -> Option<(String, Option<ObjectId>)> {
        self.last_nav
            .clone()
            .filter(|(k, _)| !k.eq_ignore_ascii_case(class))
    }

    /// `ids` with a known position, nearest to the camera first.
    pub(super) fn by_distance(&self, ids: &[ObjectId]) -> Vec<(f64, ObjectId)> {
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
    pub(super) fn nearest_of(&self, class: &str) -> Option<(f64, ObjectId)> {
        self.by_distance(&self.map.objects_of(class))
            .into_iter()
            .next()
    }

    /// The pose the interaction-pose search ranks first, not yet `tried`, for the target: the
    /// object last refused as out of reach, the placed object a slice is for, else every seen
    /// object of the class (a pickup's leaving out those placed).
    pub(super) fn pose_for(
        &self,
        step: &PlanStep,
        class: &str,
        placed_target: Option<&ObjectId>,
        tried: &HashSet<ActPose>,
    ) -> Option<ActPose> {
        let kind = mask::frame_class(class);
        let refused = self
            .last_refused
            .as_ref()
            .filter(|r| r.object_type().eq_ignore_ascii_case(&kind));
        let targets = match refused.or(placed_target) {
            Some(id) => self.map.object_points(id),
            None => {
                let exclude: Vec<ObjectId> = if step.is(StepAction::PickupObject) {
                    self.placed.iter().map(|(p, _)| p.clone()).collect()
                } else {
                    Vec::new()
                };
                self.map
                    .class_points(&kind, &exclude)
                    .into_iter()
                    .take(40)
                    .collect()
            }
        };
        let floor = self.map.floor_y()?;
        let eye = Eye {
            height_m: self.obs.camera.position.y - floor,
            tan_half_fov: self.obs.camera.tan_half_fov,
        };
        ranked_poses(&self.map, self.obs.pose.cell, eye, &targets, tried)
            .first()
            .map(|s| s.pose)
    }

    /// The pose the body stands in now.
    pub(super) fn act_pose(&self) -> ActPose {
        ActPose {
            cell: self.obs.pose.cell,
            heading: self.obs.pose.heading,
            horizon: self.obs.pose.horizon_deg,
        }
    }

    /// Walk to `pose` and look as it says.
    pub(super) fn go_to(&mut self, pose: ActPose) -> anyhow::Result<Acted> {
        self.return_to(&Pose {
            cell: pose.cell,
            heading: pose.heading,
            horizon_deg: pose.horizon,
            ..self.obs.pose
        })
    }

    /// What this agent itself put away is where it put it, even when no pixel of it shows: the
    /// object just put, of `class`, while what it went into is in view (a tomato deep in the
    /// fridge opened again), or the receptacle of `class` it went into, while the object is in
    /// view (a mug hidden by the knife put into it).
    pub(super) fn remembered(&self, class: &str) -> Option<ObjectId> {
        let kind = mask::frame_class(class);
        let recent = self.recent_put.as_ref()?;
        let (_, into) = self.placed.iter().rev().find(|(p, _)| p == recent)?;
        if recent.object_type().eq_ignore_ascii_case(&kind) && shows(&self.obs, into) {
            return Some(recent.clone());
        }
        (into.object_type().eq_ignore_ascii_case(&kind) && shows(&self.obs, recent))
            .then(|| into.clone())
    }

    /// The last object of `class` this agent placed, if the map knows where it is.
    pub(super) fn placed_of(&self, class: &str) -> Option<ObjectId> {
        let kind = mask::frame_class(class);
        self.placed
            .iter()
            .rev()
            .map(|(p, _)| p)
            .find(|p| {
                p.object_type().eq_ignore_ascii_case(&kind) && self.map.object_position(p).is_some()
            })
            .cloned()
    }

    /// The pose this agent put `object` down from.
    fn put_pose_of(&self, object: &ObjectId) -> Option<Pose> {
        let (_, receptacle) = self.placed.iter().rev().find(|(p, _)| p == object)?;
        self.put_into
            .iter()
            .rev()
            .find(|(r, _)| r == receptacle)
            .map(|(_, pose)| *pose)
    }

    /// Whether `id` shows in the current frame.
    pub(super) fn sees_instance(&self, id: &ObjectId) -> bool {
        shows(&self.obs, id)
    }

    /// The objects an interaction on `class` tries, best first: the mask's IoU ranking; for a
    /// pickup, every visible one with the just-put object first and other placed ones left out;
    /// otherwise, once there is a last target, every visible one nearest to it first.
    pub(super) fn candidates(&self, step: &PlanStep, class: &str) -> Vec<ObjectId> {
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
        if step.is(StepAction::PickupObject) {
            add_visible(&mut ranked);
            let recent = self.recent_put.as_ref();
            let placed = |id: &ObjectId| self.placed.iter().any(|(p, _)| p == id);
            let fresh: Vec<ObjectId> = ranked
                .iter()
                .filter(|id| Some(*id) == recent || !placed(id))
                .cloned()
                .collect();
            // Nothing else of the class in view: one this agent put into the container just
            // opened may be meant (the knife left in the fridge, taken again to slice there).
            ranked = if fresh.is_empty() {
                ranked
                    .into_iter()
                    .filter(|id| {
                        self.placed
                            .iter()
                            .any(|(p, r)| p == id && Some(r) == self.last_opened.as_ref())
                    })
                    .collect()
            } else {
                fresh
            };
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
            let remembered = self.remembered(class).filter(|r| !ranked.contains(r));
            let first = first.or(remembered.as_ref());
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
        // A slice of an object this agent put somewhere slices that one (the apple put into
        // the pot, the lettuce into the fridge), as the expert does.
        if let Some(target) = self
            .placed_of(class)
            .filter(|_| step.is(StepAction::SliceObject))
        {
            add_visible(&mut ranked);
            if ranked.contains(&target) {
                ranked.retain(|id| id != &target);
                ranked.insert(0, target);
            }
        }
        if step.is(StepAction::PutObject) {
            add_visible(&mut ranked);
            // The container just opened for this put (the plan opens one, then puts into its
            // class), else the receptacle used before.
            let opened = self.last_opened.as_ref().filter(|o| ranked.contains(o));
            let used = self
                .put_into
                .iter()
                .rev()
                .map(|(r, _)| r)
                .find(|r| ranked.contains(r));
            if let Some(first) = opened.or(used).cloned() {
                ranked.retain(|id| id != &first);
                ranked.insert(0, first);
            }
        }
        ranked
    }

    /// The other known objects of `class` when this agent already put something into one of
    /// that class and knows where it is: the ones a Navigation leaves out.
    pub(super) fn other_than_used(&self, class: &str) -> Vec<ObjectId> {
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
    pub(super) fn used_of(&self, class: &str) -> Option<(ObjectId, Pose)> {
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
    pub(super) fn return_to(&mut self, pose: &Pose) -> anyhow::Result<Acted> {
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

    /// Bring `class` into the segmentation from where the body stands: tilt towards where the
    /// map saw it ahead and within reach until it shows, or through every horizon for a
    /// container just opened. A blind sweep elsewhere finds nothing the frames so far did not
    /// show and costs up to six tilts: the caller tries another pose instead.
    pub(super) fn bring_into_view(&mut self, class: &str) -> anyhow::Result<bool> {
        let shows = |o: &Observation| !mask::class_mask(o, class).is_empty();
        if shows(&self.obs) {
            return Ok(true);
        }
        // What a container just opened holds, no frame has shown before.
        if self.last_opened.is_some() {
            return self.tilt_until(shows);
        }
        let pose = self.obs.pose;
        let cam = self.obs.camera.position;
        let ahead: Vec<[f64; 3]> = self
            .map
            .class_points(&mask::frame_class(class), &[])
            .into_iter()
            .filter(|p| {
                let (dx, dz) = (p[0] - cam.x, p[2] - cam.z);
                dx.hypot(dz) <= SURVEY_REACH_M
                    && off_heading_deg(dx, dz, pose.heading).abs() <= envs::geometry::FOV_DEG / 2.0
            })
            .collect();
        if ahead.is_empty() {
            return Ok(false);
        }
        self.aim_until(&ahead, shows)
    }

    /// Tilt through the horizons until `sees` holds for the frame.
    pub(super) fn tilt_until(
        &mut self,
        sees: impl Fn(&Observation) -> bool,
    ) -> anyhow::Result<bool> {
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

/// Whether standing in `cell` facing `heading` looks at `p`: within reach, and near the middle
/// of the field of view (its edges cut objects off).
fn covers(cell: Cell, heading: u8, p: &[f64; 3]) -> bool {
    let (dx, dz) = (
        p[0] - f64::from(cell.0) * GRID_M,
        p[2] - f64::from(cell.1) * GRID_M,
    );
    (STAND_MIN_M..=SURVEY_REACH_M).contains(&dx.hypot(dz))
        && off_heading_deg(dx, dz, heading).abs() <= SURVEY_HALF_ANGLE_DEG
}

/// Marks the points a pose looks at.
fn cover(covered: &mut [bool], points: &[[f64; 3]], cell: Cell, heading: u8) {
    for (done, p) in covered.iter_mut().zip(points) {
        *done |= covers(cell, heading, p);
    }
}

/// Whether `id` shows in the frame's segmentation.
fn shows(obs: &Observation, id: &ObjectId) -> bool {
    obs.instances.iter().enumerate().any(|(i, inst)| {
        inst.object.as_ref() == Some(id) && obs.frame.instance.contains(&(i as u32))
    })
}
