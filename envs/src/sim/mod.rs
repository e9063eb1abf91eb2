//! The built-in simulator: ALFRED's action semantics on AI2-THOR 2.1.0, over a scene rebuilt
//! from the episode's own data. No Unity, no GPU.

pub mod collision;
pub mod scene;
#[cfg(test)]
mod tests;
pub mod view;

use std::collections::{BTreeSet, HashMap, HashSet};
use std::sync::{Arc, OnceLock};

use crate::action::Action;
use crate::alfred::{Constants, Episode, Layouts, Trajectory};
use crate::classes;
use crate::env::{ActionFailure, Env, StepOutcome};
use crate::error::{EnvError, Result};
use crate::geometry::{Aabb, Cell, Pose, HORIZON_MAX_DEG, HORIZON_MIN_DEG};
use crate::object::{ObjectId, ObjectState, WorldState};
use crate::observation::{Instance, Observation};
use crate::render::{Quad, FIRST_OBJECT};
use scene::SimObject;

/// Objects closer than this to an interaction target do not hide it: at this scale the
/// class-size boxes are guesses. The distance was chosen on the expert replay, where shorter
/// ones lose trajectories (BENCHMARKS.md, "How many trajectories replay cleanly"); the rays
/// use the same distance.
const NEIGHBOUR_M: f64 = 0.5;

/// Horizon step of ALFRED's LookUp_15 / LookDown_15.
const LOOK_STEP_DEG: i32 = 15;

/// How the simulator decides that an interaction target is visible.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Visibility {
    /// THOR's rule: a ray from the camera reaches a point of the object within reach before
    /// any other body (parry3d ray casts against the scene's boxes and walls).
    #[default]
    Rays,
    /// A pixel of the object in the rendered frame lies within reach (occlusion included);
    /// the rule before rays, kept to measure them against.
    Rendered,
    /// Part of the object's box lies in the view frustum within reach (no occlusion, no frame).
    Geometric,
}

/// The built-in ALFRED simulator.
#[derive(Clone, Debug)]
pub struct Simulator {
    layouts: Arc<Layouts>,
    constants: Arc<Constants>,
    visibility: Visibility,
    state: Option<State>,
}

#[derive(Clone, Debug)]
struct State {
    objects: Vec<SimObject>,
    index: HashMap<ObjectId, usize>,
    navigable: HashSet<Cell>,
    agent: Pose,
    held: Option<usize>,
    heated: BTreeSet<ObjectId>,
    cooled: BTreeSet<ObjectId>,
    cleaned: BTreeSet<ObjectId>,
    visibility: Visibility,
    /// Built at reset for rendered visibility; on the first frame otherwise (geometric replays
    /// never need it).
    room: OnceLock<Vec<Quad>>,
    scratch: view::Scratch,
    /// Bumped by every successful action, so a rendered view is reused until something changes.
    version: u64,
}

impl Simulator {
    pub fn new(layouts: Arc<Layouts>, constants: Arc<Constants>) -> Simulator {
        Simulator {
            layouts,
            constants,
            visibility: Visibility::default(),
            state: None,
        }
    }

    /// Choose the visibility rule (takes effect at the next reset).
    pub fn with_visibility(mut self, visibility: Visibility) -> Simulator {
        self.visibility = visibility;
        self
    }

    /// Render the current egocentric frame.
    pub fn observe(&self) -> Result<Observation> {
        let state = self.state.as_ref().ok_or(EnvError::NotReset)?;
        Ok(state.observe())
    }

    /// Restore a trajectory's scene (all annotations of a trajectory share it).
    pub fn reset_trajectory(&mut self, trajectory: &Trajectory) -> Result<Pose> {
        let floor_plan = &trajectory.scene.floor_plan;
        let layout = self
            .layouts
            .get(floor_plan)
            .ok_or_else(|| EnvError::MissingLayout {
                task: trajectory.task.clone(),
                floor_plan: floor_plan.clone(),
            })?;
        let setup = scene::build(trajectory, layout)?;
        // Walls are the room's outer edge at the scene's start, so they are built at reset
        // (objects move later) wherever visibility needs them.
        let room = match self.visibility {
            Visibility::Rendered | Visibility::Rays => {
                OnceLock::from(view::room(&setup.navigable, &setup.objects))
            }
            Visibility::Geometric => OnceLock::new(),
        };
        let index = setup
            .objects
            .iter()
            .enumerate()
            .map(|(i, o)| (o.id.clone(), i))
            .collect();
        self.state = Some(State {
            objects: setup.objects,
            index,
            navigable: setup.navigable,
            agent: setup.start,
            held: None,
            heated: BTreeSet::new(),
            cooled: BTreeSet::new(),
            cleaned: BTreeSet::new(),
            visibility: self.visibility,
            room,
            scratch: view::Scratch::default(),
            version: 0,
        });
        Ok(setup.start)
    }

    /// The navigable grid cells of the current scene, sorted.
    pub fn navigable_cells(&self) -> Vec<Cell> {
        let mut cells: Vec<Cell> = self
            .state
            .iter()
            .flat_map(|s| s.navigable.iter().copied())
            .collect();
        cells.sort_unstable();
        cells
    }

    /// The agent's pose, once reset.
    pub fn agent_pose(&self) -> Option<Pose> {
        self.state.as_ref().map(|s| s.agent)
    }

    /// The box the view and reach tests use for an object.
    pub fn object_box(&self, id: &ObjectId) -> Option<Aabb> {
        let s = self.state.as_ref()?;
        s.index.get(id).map(|&i| s.objects[i].aabb())
    }

    /// AI2-THOR's `TeleportFull`: put the agent on a navigable cell with any heading and an
    /// allowed horizon. A refused pose is a failure, as in THOR.
    pub fn teleport(&mut self, pose: Pose) -> Result<Option<ActionFailure>> {
        let state = self.state_mut()?;
        if !(HORIZON_MIN_DEG..=HORIZON_MAX_DEG).contains(&pose.horizon_deg) {
            return Ok(Some(ActionFailure::HorizonLimit {
                horizon_deg: pose.horizon_deg,
            }));
        }
        if !state.navigable.contains(&pose.cell) {
            return Ok(Some(ActionFailure::Blocked));
        }
        state.agent = Pose {
            y_m: state.agent.y_m,
            ..pose
        };
        state.version += 1;
        Ok(None)
    }

    /// AI2-THOR's `CleanObject`: ALFRED sends it for the dirty objects in a basin whose faucet
    /// it turned on; the object must exist and be dirtyable.
    pub fn clean(&mut self, id: &ObjectId) -> Result<Option<ActionFailure>> {
        let state = self.state_mut()?;
        let Some(&i) = state.index.get(id) else {
            return Ok(Some(ActionFailure::NoSuchObject { object: id.clone() }));
        };
        if !state.objects[i].class.flags.dirtyable {
            return Ok(Some(ActionFailure::Unsupported {
                object: id.clone(),
                property: "dirtyable".into(),
            }));
        }
        state.objects[i].is_dirty = false;
        state.version += 1;
        Ok(None)
    }

    fn state_mut(&mut self) -> Result<&mut State> {
        self.state.as_mut().ok_or(EnvError::NotReset)
    }
}

impl Env for Simulator {
    fn reset(&mut self, episode: &Episode) -> Result<Pose> {
        self.reset_trajectory(&episode.trajectory)
    }

    fn step(&mut self, action: &Action) -> Result<StepOutcome> {
        let constants = Arc::clone(&self.constants);
        let state = self.state_mut()?;
        let failure = state.apply(action, &constants).err();
        if failure.is_none() {
            state.version += 1;
        }
        Ok(StepOutcome {
            failure,
            pose: state.agent,
        })
    }

    fn world_state(&self) -> Result<WorldState> {
        self.state
            .as_ref()
            .map(State::snapshot)
            .ok_or(EnvError::NotReset)
    }

    fn observe(&self) -> Result<Observation> {
        Simulator::observe(self)
    }
}

type Outcome = std::result::Result<(), ActionFailure>;

impl State {
    fn apply(&mut self, action: &Action, constants: &Constants) -> Outcome {
        match action {
            Action::MoveAhead => {
                let next = self.agent.ahead();
                if !self.navigable.contains(&next) {
                    return Err(ActionFailure::Blocked);
                }
                self.agent.cell = next;
            }
            Action::RotateLeft => self.agent.heading = (self.agent.heading + 3) % 4,
            Action::RotateRight => self.agent.heading = (self.agent.heading + 1) % 4,
            Action::LookUp | Action::LookDown => {
                let step = if *action == Action::LookUp {
                    -LOOK_STEP_DEG
                } else {
                    LOOK_STEP_DEG
                };
                let horizon_deg = self.agent.horizon_deg + step;
                if !(HORIZON_MIN_DEG..=HORIZON_MAX_DEG).contains(&horizon_deg) {
                    return Err(ActionFailure::HorizonLimit { horizon_deg });
                }
                self.agent.horizon_deg = horizon_deg;
            }
            Action::Pickup(id) => self.pickup(id)?,
            Action::Put(id) => self.put(id, constants)?,
            Action::Open(id) | Action::Close(id) => {
                let open = matches!(action, Action::Open(_));
                let i = self.interactable(id, "openable", |o| o.class.flags.openable)?;
                if self.objects[i].is_open == open {
                    let state = if open { "open" } else { "closed" };
                    return Err(already(id, state));
                }
                self.objects[i].is_open = open;
                if !open && id.as_str().contains("Fridge") {
                    self.mark_contents_of_first("Fridge", Mark::Cooled);
                }
            }
            Action::ToggleOn(id) | Action::ToggleOff(id) => {
                let on = matches!(action, Action::ToggleOn(_));
                let i = self.interactable(id, "toggleable", |o| o.class.flags.toggleable)?;
                if self.objects[i].is_toggled == on {
                    return Err(already(id, if on { "on" } else { "off" }));
                }
                self.objects[i].is_toggled = on;
                if on && id.as_str().contains("Faucet") {
                    self.clean_basin_near(i);
                }
                if on && id.as_str().contains("Microwave") {
                    self.mark_contents_of_first("Microwave", Mark::Heated);
                }
            }
            Action::Slice(id) => self.slice(id)?,
        }
        Ok(())
    }

    /// Look up a target that must exist, have `property`, and be visible within reach.
    fn interactable(
        &self,
        id: &ObjectId,
        property: &str,
        has: impl Fn(&SimObject) -> bool,
    ) -> std::result::Result<usize, ActionFailure> {
        let &i = self
            .index
            .get(id)
            .ok_or_else(|| ActionFailure::NoSuchObject { object: id.clone() })?;
        if !has(&self.objects[i]) {
            return Err(ActionFailure::Unsupported {
                object: id.clone(),
                property: property.to_string(),
            });
        }
        if !self.visible(i) {
            return Err(ActionFailure::NotVisible { object: id.clone() });
        }
        Ok(i)
    }

    fn pickup(&mut self, id: &ObjectId) -> Outcome {
        if let Some(h) = self.held {
            return Err(ActionFailure::HandFull {
                holding: self.objects[h].id.clone(),
            });
        }
        let i = self.interactable(id, "pickupable", |o| o.class.flags.pickupable)?;
        self.objects[i].parent = None;
        self.held = Some(i);
        Ok(())
    }

    fn put(&mut self, receptacle: &ObjectId, constants: &Constants) -> Outcome {
        let held = self.held.ok_or(ActionFailure::HandEmpty)?;
        let r = self.interactable(receptacle, "a receptacle", |o| o.class.flags.receptacle)?;
        let object = self.objects[held].id.clone();
        if r == held || self.ancestors(r).contains(&held) {
            return Err(ActionFailure::NotAllowedIn {
                object,
                receptacle: receptacle.clone(),
            });
        }
        let recep = &self.objects[r];
        if recep.is_container() && !recep.is_open {
            return Err(ActionFailure::ReceptacleClosed {
                receptacle: receptacle.clone(),
            });
        }
        let class = self.objects[held].class;
        // ALFRED's ThorEnv puts with forceAction, which lifts THOR's receptacle restrictions
        // (the expert puts knives into fridges): constants.json's pairs, or anything that fits.
        if !constants.accepts(recep.class.name, class.name) && !fits(&class, &recep.class) {
            return Err(ActionFailure::NotAllowedIn {
                object,
                receptacle: receptacle.clone(),
            });
        }
        let place = self.placement(r, held);
        self.move_with_contents(held, place);
        self.objects[held].parent = Some(r);
        self.held = None;
        Ok(())
    }

    fn slice(&mut self, id: &ObjectId) -> Outcome {
        let has_knife = self
            .held
            .is_some_and(|h| self.objects[h].class.name.contains("Knife"));
        if !has_knife {
            return Err(ActionFailure::NoKnife);
        }
        if self
            .index
            .get(id)
            .is_some_and(|&i| self.objects[i].is_sliced)
        {
            return Err(already(id, "sliced"));
        }
        let i = self.interactable(id, "sliceable", |o| o.class.flags.sliceable)?;
        let whole = self.objects[i].clone();
        let piece_type = classes::sliced_class(whole.class.name);
        let Some(piece_class) = classes::class(&piece_type) else {
            return Err(ActionFailure::Unsupported {
                object: id.clone(),
                property: "sliceable into a known class".into(),
            });
        };
        self.objects[i].is_sliced = true;
        let count = classes::slice_count(whole.class.name);
        for n in 1..=count {
            let mut piece = whole.clone();
            piece.id = whole.id.child(&format!("{piece_type}_{n}"));
            piece.set_class(piece_class);
            // Lay the pieces side by side along the whole object's long axis (its local x, the
            // first class size), spread over its length, turned by its yaw as Unity turns
            // local x: (cos θ, 0, −sin θ).
            let spacing = (whole.class.size_m[0] / count as f64).max(piece_class.size_m[2]);
            let offset = (n as f64 - (count as f64 + 1.0) / 2.0) * spacing;
            let yaw = whole.yaw_deg.unwrap_or(0.0).to_radians();
            piece.position[0] += offset * yaw.cos();
            piece.position[2] -= offset * yaw.sin();
            self.index.insert(piece.id.clone(), self.objects.len());
            self.objects.push(piece);
        }
        Ok(())
    }

    /// Visible: present, not held, not shut in a closed container, and in view within reach.
    fn visible(&self, i: usize) -> bool {
        if self.hidden(i) {
            return false;
        }
        match self.visibility {
            Visibility::Geometric => self
                .agent
                .camera()
                .sees_within_reach(&self.objects[i].aabb()),
            Visibility::Rays => {
                let mut scratch = self.scratch.lock();
                let version = self.version;
                if scratch.geometry.as_ref().is_none_or(|(v, _)| *v != version) {
                    let bodies = view::bodies(self.room(), &self.objects, |j| self.hidden(j));
                    scratch.geometry = Some((version, collision::Geometry::new(bodies)));
                }
                let Some((_, geometry)) = scratch.geometry.as_ref() else {
                    return false;
                };
                let target = self.objects[i].aabb();
                let camera = self.agent.camera();
                let around = self.ancestors(i);
                let support = self.objects[i].parent.map(|r| self.objects[r].aabb());
                let blocks = |j: usize| {
                    let b = self.objects[j].aabb();
                    j != i
                        && !around.contains(&j)
                        && !self.ancestors(j).contains(&i)
                        && b.distance(&target) > NEIGHBOUR_M
                        && !support.is_some_and(|r| overhangs(&self.objects[j], &b, &r, &target))
                        && b.horizontal_distance(&camera.position) > AGENT_RADIUS_M
                };
                geometry.visible(&camera, &target, blocks)
            }
            Visibility::Rendered => {
                let mut scratch = self.scratch.lock();
                let view::ScratchData {
                    renderer,
                    seen,
                    rendered,
                    ..
                } = &mut *scratch;
                let camera = self.agent.camera();
                if seen.as_ref().is_none_or(|(v, _)| *v != self.version) {
                    if *rendered != Some(self.version) {
                        let solids =
                            view::solids(&self.objects, |j| self.ancestors(j), |j| self.hidden(j));
                        renderer.render(&camera, self.room(), &solids);
                        *rendered = Some(self.version);
                    }
                    let frame = renderer.frame();
                    *seen = Some((
                        self.version,
                        view::within_reach(frame, &camera, self.objects.len()),
                    ));
                }
                let by_pixel = seen
                    .as_ref()
                    .is_some_and(|(_, s)| s.get(i).copied().unwrap_or(false));
                let target = self.objects[i].aabb();
                let blocks = |instance: u32| match instance.checked_sub(FIRST_OBJECT) {
                    Some(j) => self
                        .objects
                        .get(j as usize)
                        .is_none_or(|o| o.aabb().distance(&target) > NEIGHBOUR_M),
                    None => true,
                };
                by_pixel || view::sample_seen(renderer.frame(), &camera, &target, blocks)
            }
        }
    }

    fn room(&self) -> &[Quad] {
        self.room
            .get_or_init(|| view::room(&self.navigable, &self.objects))
    }

    /// Not drawn at all: sliced away, in the hand, or shut in a closed container.
    fn hidden(&self, i: usize) -> bool {
        self.objects[i].is_sliced || self.held == Some(i) || self.enclosed(i)
    }

    fn observe(&self) -> Observation {
        let camera = self.agent.camera();
        let frame = {
            let mut scratch = self.scratch.lock();
            if scratch.rendered != Some(self.version) {
                let solids = view::solids(&self.objects, |j| self.ancestors(j), |j| self.hidden(j));
                scratch.renderer.render(&camera, self.room(), &solids);
                scratch.rendered = Some(self.version);
            }
            scratch.renderer.frame().clone()
        };
        let mut instances: Vec<Instance> = ["Nothing", "Floor", "Wall"]
            .iter()
            .map(|class| Instance {
                object: None,
                class: class.to_string(),
            })
            .collect();
        debug_assert_eq!(instances.len(), FIRST_OBJECT as usize);
        instances.extend(self.objects.iter().map(|o| Instance {
            object: Some(o.id.clone()),
            class: o.class.name.to_string(),
        }));
        Observation {
            pose: self.agent,
            camera,
            frame,
            instances,
        }
    }

    fn enclosed(&self, i: usize) -> bool {
        self.ancestors(i)
            .iter()
            .any(|&a| self.objects[a].is_container() && !self.objects[a].is_open)
    }

    /// Receptacles holding `i`, innermost first.
    fn ancestors(&self, i: usize) -> Vec<usize> {
        let mut out = Vec::new();
        let mut at = self.objects[i].parent;
        while let Some(p) = at {
            if out.contains(&p) {
                break;
            }
            out.push(p);
            at = self.objects[p].parent;
        }
        out
    }

    /// Everything inside or on `i`, nested contents included, in object order.
    fn contents(&self, i: usize) -> Vec<usize> {
        (0..self.objects.len())
            .filter(|&j| j != i && self.ancestors(j).contains(&i))
            .collect()
    }

    /// Where a put object lands: where the view axis meets the receptacle's surface (inside
    /// it, for containers), kept on the receptacle. THOR places where the agent aims.
    fn placement(&self, r: usize, object: usize) -> [f64; 3] {
        let b = self.objects[r].aabb();
        let cam = self.agent.camera();
        let half_height = self.objects[object].class.size_m[1] / 2.0;
        let container = self.objects[r].is_container();
        let plane_y = if container { b.center().y } else { b.max.y };
        // The heading's unit vector on the floor, and how far ahead the view axis meets the plane.
        let yaw = f64::from(self.agent.rotation_deg()).to_radians();
        let flat = nalgebra::Vector2::new(yaw.sin(), yaw.cos());
        let along_ray = (plane_y - cam.position.y) / cam.forward.y;
        let ahead_m = if cam.forward.y < -1e-6 {
            (along_ray * cam.forward.xz().norm()).clamp(0.0, 1.0)
        } else {
            0.75
        };
        let inset = |lo: f64, hi: f64, v: f64| {
            let m = ((hi - lo) / 2.0).min(0.1);
            v.max(lo + m).min(hi - m)
        };
        let x = inset(b.min.x, b.max.x, cam.position.x + flat.x * ahead_m);
        let z = inset(b.min.z, b.max.z, cam.position.z + flat.y * ahead_m);
        let y = if container {
            let d = (x - cam.position.x).hypot(z - cam.position.z);
            let aimed = cam.position.y - d * f64::from(self.agent.horizon_deg).to_radians().tan();
            aimed.min(b.max.y - half_height).max(b.min.y + half_height)
        } else {
            // A surface inside another solid (a basin in its counter) would hide what is put
            // on it, where THOR shows it: rest it on the top of the solids around that point.
            let mut top = b.max.y;
            while let Some(above) = (0..self.objects.len())
                .filter(|&j| j != r && j != object && !self.hidden(j))
                .filter(|&j| !self.objects[j].class.flags.pickupable)
                .map(|j| self.objects[j].aabb())
                // Around it from below (a counter around its basin), not resting on it.
                .filter(|a| {
                    a.contains_xz(x, z) && a.min.y <= b.min.y + 0.02 && a.max.y > top + 1e-6
                })
                .map(|a| a.max.y)
                .reduce(f64::max)
            {
                top = above;
            }
            top + half_height
        };
        [x, y, z]
    }

    fn move_with_contents(&mut self, i: usize, to: [f64; 3]) {
        let from = self.objects[i].position;
        let delta = [to[0] - from[0], to[1] - from[1], to[2] - from[2]];
        for j in self.contents(i).into_iter().chain([i]) {
            for (p, d) in self.objects[j].position.iter_mut().zip(delta) {
                *p += d;
            }
        }
    }

    /// ThorEnv: a faucet turned on cleans what lies in the closest visible sink basin.
    fn clean_basin_near(&mut self, faucet: usize) {
        let at = self.objects[faucet].position;
        let basin = (0..self.objects.len())
            .filter(|&j| self.objects[j].id.as_str().contains("SinkBasin") && self.visible(j))
            .min_by(|&a, &b| {
                let d = |j: usize| scene::distance(self.objects[j].position, at);
                d(a).total_cmp(&d(b))
            });
        if let Some(basin) = basin {
            for j in self.contents(basin) {
                self.objects[j].is_dirty = false;
                self.cleaned.insert(self.objects[j].id.clone());
            }
        }
    }

    /// ThorEnv: heating and cooling mark the contents of the *first* appliance in metadata order.
    fn mark_contents_of_first(&mut self, kind: &str, mark: Mark) {
        let Some(first) = self.objects.iter().position(|o| o.class.name == kind) else {
            return;
        };
        for j in self.contents(first) {
            let id = self.objects[j].id.clone();
            match mark {
                Mark::Heated => self.heated.insert(id),
                Mark::Cooled => self.cooled.insert(id),
            };
        }
    }

    fn snapshot(&self) -> WorldState {
        let objects = (0..self.objects.len())
            .map(|i| {
                let o = &self.objects[i];
                let f = o.class.flags;
                let ids =
                    |v: Vec<usize>| v.into_iter().map(|j| self.objects[j].id.clone()).collect();
                ObjectState {
                    id: o.id.clone(),
                    object_type: o.class.name.to_string(),
                    position: o.position,
                    pickupable: f.pickupable,
                    receptacle: f.receptacle,
                    openable: f.openable,
                    toggleable: f.toggleable,
                    sliceable: f.sliceable,
                    is_open: o.is_open,
                    is_toggled: o.is_toggled,
                    is_sliced: o.is_sliced,
                    is_dirty: o.is_dirty,
                    visible: self.visible(i),
                    receptacle_object_ids: ids(self.contents(i)),
                    parent_receptacles: ids(self.ancestors(i)),
                }
            })
            .collect();
        WorldState {
            agent: self.agent,
            objects,
            inventory: self
                .held
                .map(|h| self.objects[h].id.clone())
                .into_iter()
                .collect(),
            heated: self.heated.clone(),
            cooled: self.cooled.clone(),
            cleaned: self.cleaned.clone(),
        }
    }
}

/// Furniture over the receptacle that holds the target (a counter or a drawer over a cabinet, a
/// shelf over a shelf, a wall cabinet over a counter): in THOR its front is flush with the opening the agent looks through,
/// while the class-size boxes here overhang it, so it does not hide what the receptacle holds.
fn overhangs(o: &SimObject, b: &Aabb, receptacle: &Aabb, target: &Aabb) -> bool {
    !o.class.flags.pickupable
        && b.min.y >= target.max.y
        && b.min.x < receptacle.max.x
        && receptacle.min.x < b.max.x
        && b.min.z < receptacle.max.z
        && receptacle.min.z < b.max.z
}

/// The agent's body radius: THOR never lets furniture come closer to the camera's vertical
/// axis, so a box that does (a wall cabinet's class-size depth over the counter, a towel on the
/// wall beside the agent) is a guess that is too big there, not an occluder.
const AGENT_RADIUS_M: f64 = 0.2;

#[derive(Clone, Copy)]
enum Mark {
    Heated,
    Cooled,
}

/// Whether an object's sorted extents fit inside a receptacle's.
fn fits(object: &classes::Class, receptacle: &classes::Class) -> bool {
    let sorted = |mut v: [f64; 3]| {
        v.sort_by(f64::total_cmp);
        v
    };
    let (o, r) = (sorted(object.size_m), sorted(receptacle.size_m));
    o.iter().zip(&r).all(|(a, b)| a <= b)
}

fn already(id: &ObjectId, state: &str) -> ActionFailure {
    ActionFailure::AlreadyInState {
        object: id.clone(),
        state: state.to_string(),
    }
}
