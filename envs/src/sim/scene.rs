//! Rebuilding one ALFRED scene from ONE trajectory and its floor plan's layout.
//!
//! - Static objects (receptacles, appliances, lamps, faucets) come from the objectIds the layout
//!   and the trajectory name; an id encodes the position.
//! - Pickupables come from `scene.object_poses` (a repeated name is another instance).
//! - Initial parents: the plan's `coordinateReceptacleObjectId` where the expert picks an object
//!   up before moving it, otherwise geometry (see [`infer_parent`]).
//! - Navigable cells: the layout's reachable points, the start cell and the cells the expert
//!   walks through (the layouts were computed in the default scene and miss cells of some
//!   episodes: docs/alfred.md §5; 666 train trajectories step off reachable ∪ its neighbours),
//!   plus their 4-neighbours where no furniture stands. Furniture boxes are first cut back from
//!   the standing cells.

use std::collections::{BTreeSet, HashMap, HashSet};

use crate::alfred::trajectory::{coordinate_position, Trajectory};
use crate::alfred::Layout;
use crate::classes::{self, Class};
use crate::error::{EnvError, Result};
use crate::geometry::{Aabb, Cell, Pose, GRID_M};
use crate::object::ObjectId;

/// One object of the simulated scene.
#[derive(Clone, Debug)]
pub struct SimObject {
    pub id: ObjectId,
    pub class: Class,
    /// The id's position for statics, the pose's for pickupables (metres).
    pub position: [f64; 3],
    /// Known only for pickupables.
    pub yaw_deg: Option<f64>,
    pub parent: Option<usize>,
    pub is_open: bool,
    pub is_toggled: bool,
    pub is_dirty: bool,
    /// Sliced away: the object is gone and its pieces exist instead.
    pub is_sliced: bool,
    /// The box relative to `position`: min and max corners.
    pub extent: ([f64; 3], [f64; 3]),
}

impl SimObject {
    fn new(id: ObjectId, class: Class, position: [f64; 3], yaw_deg: Option<f64>) -> SimObject {
        SimObject {
            id,
            class,
            position,
            yaw_deg,
            parent: None,
            is_open: class.starts_open,
            is_toggled: false,
            is_dirty: false,
            is_sliced: false,
            extent: class_extent(class, position),
        }
    }

    /// Become another class (a slice of the whole), taking that class's size.
    pub fn set_class(&mut self, class: Class) {
        self.class = class;
        self.extent = class_extent(class, self.position);
    }

    /// The object's box in the world.
    pub fn aabb(&self) -> Aabb {
        let ([a, b, c], [d, e, f]) = self.extent;
        let [x, y, z] = self.position;
        Aabb {
            min: nalgebra::Point3::new(x + a, y + b, z + c),
            max: nalgebra::Point3::new(x + d, y + e, z + f),
        }
    }

    /// A container that hides and guards its contents while closed.
    pub fn is_container(&self) -> bool {
        self.class.flags.openable && self.class.flags.receptacle
    }
}

/// A class's box around `position`. Statics whose id sits near the floor are anchored at their
/// base (THOR puts furniture pivots there), everything else at its centre.
fn class_extent(class: Class, position: [f64; 3]) -> ([f64; 3], [f64; 3]) {
    let [hx, hy, hz] = class.half_extents();
    let y = position[1];
    let center_dy = if !class.flags.pickupable && y < hy {
        y.max(0.0) + hy - y
    } else {
        0.0
    };
    ([-hx, center_dy - hy, -hz], [hx, center_dy + hy, hz])
}

/// Where the agent stands there is no furniture: cut each static box back from the navigable
/// cells around it (keeping the object's own position inside), since the class sizes are
/// guesses and footprints are square. Boxes entirely above the camera are left alone.
fn clear_standing_room(objects: &mut [SimObject], navigable: &HashSet<Cell>) {
    const CLEARANCE_M: f64 = 0.25;
    for o in objects.iter_mut().filter(|o| !o.class.flags.pickupable) {
        let b = o.aabb();
        if b.min.y > 1.6 {
            continue;
        }
        let [px, _, pz] = o.position;
        let (mut lo, mut hi) = o.extent;
        let cell = |v: f64| (v / GRID_M).round() as i32;
        let reach = CLEARANCE_M + GRID_M;
        let mut near: Vec<Cell> = Vec::new();
        for x in cell(b.min.x - reach)..=cell(b.max.x + reach) {
            for z in cell(b.min.z - reach)..=cell(b.max.z + reach) {
                if navigable.contains(&(x, z)) {
                    near.push((x, z));
                }
            }
        }
        // Nearest cells first, so the first cuts are the ones that matter.
        near.sort_by(|a, b| {
            let d = |c: &Cell| (f64::from(c.0) * GRID_M - px).hypot(f64::from(c.1) * GRID_M - pz);
            d(a).total_cmp(&d(b))
        });
        for (x, z) in near {
            let (cx, cz) = (f64::from(x) * GRID_M - px, f64::from(z) * GRID_M - pz);
            // The disc of the agent at this cell against the current box (relative coordinates).
            let dx = cx - cx.max(lo[0]).min(hi[0]);
            let dz = cz - cz.max(lo[2]).min(hi[2]);
            if dx.hypot(dz) >= CLEARANCE_M {
                continue;
            }
            // Candidate cuts that keep the position (0, 0) inside; move the side nearest the
            // cell, by the least.
            let cuts = [
                (0, true, cx - CLEARANCE_M),
                (0, false, cx + CLEARANCE_M),
                (2, true, cz - CLEARANCE_M),
                (2, false, cz + CLEARANCE_M),
            ];
            let best = cuts
                .iter()
                .filter(|&&(axis, is_max, v)| {
                    if is_max {
                        v > 0.02 && v < hi[axis]
                    } else {
                        v < -0.02 && v > lo[axis]
                    }
                })
                .map(|&(axis, is_max, v)| {
                    let moved = if is_max { hi[axis] - v } else { v - lo[axis] };
                    (axis, is_max, v, moved)
                })
                .min_by(|a, b| a.3.total_cmp(&b.3));
            if let Some((axis, is_max, v, _)) = best {
                if is_max {
                    hi[axis] = v;
                } else {
                    lo[axis] = v;
                }
            }
        }
        o.extent = (lo, hi);
    }
}

/// The reconstructed scene before any action.
#[derive(Clone, Debug)]
pub struct SceneSetup {
    pub objects: Vec<SimObject>,
    pub navigable: HashSet<Cell>,
    pub start: Pose,
}

/// The scene `trajectory` starts in, on its floor plan's `layout`.
pub fn build(trajectory: &Trajectory, layout: &Layout) -> Result<SceneSetup> {
    let mut scene = SceneObjects::default();
    add_statics(trajectory, layout, &mut scene)?;
    add_coordinate_statics(trajectory, &mut scene);
    add_missing_faucets(&mut scene);
    let first_static_pickupable = scene.objects.len();
    add_pickupables(trajectory, &mut scene)?;
    let mut objects = scene.objects;
    set_initial_states(trajectory, &mut objects);

    let from_plan = assign_parents(trajectory, &mut objects, first_static_pickupable);
    open_containers_the_expert_uses_without_opening(trajectory, &mut objects, &from_plan);

    let init = &trajectory.scene.init_action;
    let start = Pose::from_thor(init.x, init.y, init.z, init.rotation, init.horizon);
    let standing = standing_cells(trajectory, layout, start);
    clear_standing_room(&mut objects, &standing);
    let navigable = navigable_cells(&standing, &objects);
    Ok(SceneSetup {
        objects,
        navigable,
        start,
    })
}

/// The objects of a scene being built, each id once, in the order first added.
#[derive(Default)]
struct SceneObjects {
    objects: Vec<SimObject>,
    index: HashMap<ObjectId, usize>,
}

impl SceneObjects {
    /// Adds `object` unless an object of its id is there already.
    fn add(&mut self, object: SimObject) {
        if !self.index.contains_key(&object.id) {
            self.index.insert(object.id.clone(), self.objects.len());
            self.objects.push(object);
        }
    }
}

/// The class of a THOR object type, or the error that names the task and object.
fn class_of(task: &str, object_type: &str, object_id: &str) -> Result<Class> {
    classes::class(object_type).ok_or_else(|| EnvError::UnknownObjectType {
        task: task.to_string(),
        object_type: object_type.to_string(),
        object_id: object_id.to_string(),
    })
}

/// Statics, in a stable order: layout keys first, then ids the plan names; a static whose
/// id names a parent comes after that parent.
fn add_statics(trajectory: &Trajectory, layout: &Layout, scene: &mut SceneObjects) -> Result<()> {
    let task = trajectory.task.as_str();
    for id in static_ids(trajectory, layout) {
        let object_type = id.object_type().to_string();
        let class = class_of(task, &object_type, id.as_str())?;
        let Some(position) = id.position() else {
            return Err(EnvError::Data {
                file: trajectory.split.clone(),
                item: task.to_string(),
                message: format!("objectId {id:?} does not encode a position"),
            });
        };
        if let Some(parent_id) = id.parent() {
            let parent_type = parent_id.first_field().to_string();
            let parent_class = class_of(task, &parent_type, parent_id.as_str())?;
            scene.add(SimObject::new(parent_id, parent_class, position, None));
        }
        scene.add(SimObject::new(id, class, position, None));
    }
    Ok(())
}

/// Statics only the plan's coordinate fields place: a layout lists some receptacles only, and
/// many floor plans miss one the agent may be sent to (such as StoveBurner).
fn add_coordinate_statics(trajectory: &Trajectory, scene: &mut SceneObjects) {
    for (kind, at) in coordinate_statics(trajectory) {
        let Some(class) = classes::class(kind).filter(|c| !c.flags.pickupable) else {
            continue;
        };
        let known = scene
            .objects
            .iter()
            .any(|o| o.class.name == kind && distance(o.position, at) < SAME_STATIC_M);
        if !known {
            scene.add(SimObject::new(ObjectId::at(kind, at), class, at, None));
        }
    }
}

/// Every THOR sink has its faucet, but the data names only the faucets an expert used: a
/// sink whose faucet is unnamed gets one just above its basin (in ALFRED's plans the faucet
/// used stands close to its sink and a little higher).
fn add_missing_faucets(scene: &mut SceneObjects) {
    let basins: Vec<[f64; 3]> = scene
        .objects
        .iter()
        .filter(|o| o.class.name == "SinkBasin")
        .map(|o| o.position)
        .collect();
    let Some(faucet) = classes::class("Faucet") else {
        return;
    };
    for at in basins {
        let has_faucet = scene.objects.iter().any(|o| {
            o.class.name == "Faucet"
                && (o.position[0] - at[0]).hypot(o.position[2] - at[2]) < FAUCET_OF_SINK_M
        });
        if !has_faucet {
            let p = [at[0], at[1] + FAUCET_ABOVE_SINK_M, at[2]];
            scene.add(SimObject::new(ObjectId::at("Faucet", p), faucet, p, None));
        }
    }
}

/// The pickupables of the scene's object poses (a repeated name is another instance).
fn add_pickupables(trajectory: &Trajectory, scene: &mut SceneObjects) -> Result<()> {
    for pose in &trajectory.scene.object_poses {
        let object_type = pose.object_name.split('_').next().unwrap_or("");
        let class = class_of(&trajectory.task, object_type, &pose.object_name)?;
        let p = [pose.position.x, pose.position.y, pose.position.z];
        let id = ObjectId::at(object_type, p);
        scene.add(SimObject::new(id, class, p, Some(pose.rotation.y)));
    }
    Ok(())
}

/// The scene's recorded toggles, and dirt on every dirtyable where the scene is dirty.
fn set_initial_states(trajectory: &Trajectory, objects: &mut [SimObject]) {
    for toggle in &trajectory.scene.object_toggles {
        for o in objects
            .iter_mut()
            .filter(|o| o.class.name == toggle.object_type)
        {
            o.is_toggled = toggle.is_on;
        }
    }
    if trajectory.scene.dirty_and_empty {
        for o in objects.iter_mut().filter(|o| o.class.flags.dirtyable) {
            o.is_dirty = true;
        }
    }
}

/// A coordinate this close to a known static of its class is that static.
const SAME_STATIC_M: f64 = 0.5;
/// A faucet this close (on the floor) to a sink basin is that sink's.
const FAUCET_OF_SINK_M: f64 = 0.6;
/// How much higher than its sink's id position a synthesised faucet sits.
const FAUCET_ABOVE_SINK_M: f64 = 0.16;

/// (class, position) of the receptacles and objects the plan's coordinate fields name, in plan
/// order. Basins are left out: their ids carry the parent's position, which a coordinate lacks.
fn coordinate_statics(trajectory: &Trajectory) -> Vec<(&str, [f64; 3])> {
    let Some(plan) = &trajectory.plan else {
        return Vec::new();
    };
    plan.high_pddl
        .iter()
        .flat_map(|hp| {
            let pa = &hp.planner_action;
            [
                &pa.coordinate_object_id,
                &pa.coordinate_receptacle_object_id,
            ]
        })
        .flatten()
        .filter_map(coordinate_position)
        .filter(|(kind, _)| !kind.ends_with("Basin"))
        .collect()
}

/// Non-pickupable objectIds named by the layout and by the plan, first-seen order.
fn static_ids(trajectory: &Trajectory, layout: &Layout) -> Vec<ObjectId> {
    let mut seen = BTreeSet::new();
    let mut ids = Vec::new();
    let mut push = |raw: &str| {
        let id = ObjectId(raw.to_string());
        let pickupable = classes::class(id.first_field()).is_some_and(|c| c.flags.pickupable);
        if !pickupable && seen.insert(raw.to_string()) {
            ids.push(id);
        }
    };
    for raw in layout.receptacle_poses.keys() {
        push(raw);
    }
    if let Some(plan) = &trajectory.plan {
        for hp in &plan.high_pddl {
            let pa = &hp.planner_action;
            for raw in [&pa.object_id, &pa.receptacle_object_id]
                .into_iter()
                .flatten()
            {
                push(raw);
            }
        }
        for low in &plan.low_actions {
            let api = &low.api_action;
            for raw in [&api.object_id, &api.receptacle_object_id]
                .into_iter()
                .flatten()
            {
                push(raw);
            }
        }
    }
    ids
}

/// Returns which parents the plan recorded (the rest are geometric guesses).
fn assign_parents(
    trajectory: &Trajectory,
    objects: &mut [SimObject],
    first_pickupable: usize,
) -> Vec<bool> {
    let mut known = vec![false; objects.len()];
    if let Some(plan) = &trajectory.plan {
        let mut moved = HashSet::new();
        let mut last_goto: Option<&str> = None;
        for hp in &plan.high_pddl {
            let pa = &hp.planner_action;
            if pa.action == "GotoLocation" {
                last_goto = hp.discrete_action.args.first().map(String::as_str);
            }
            if pa.action == "SliceObject" {
                // Evidence of the initial place only while the object has not been moved.
                let evidence = slice_evidence(plan, hp.high_idx, last_goto, objects)
                    .or_else(|| sliced_in_place(trajectory, hp.high_idx, objects))
                    .filter(|&(target, _)| !moved.contains(&objects[target].id));
                if let Some((target, parent)) = evidence {
                    objects[target].parent = Some(parent);
                    known[target] = true;
                }
                continue;
            }
            if pa.action != "PickupObject" {
                continue;
            }
            let Some(raw) = &pa.object_id else { continue };
            let id = ObjectId(raw.clone());
            // A slice's initial place is its whole object's place.
            let whole = id.parent().filter(|_| raw.contains("Sliced")).unwrap_or(id);
            if !moved.insert(whole.clone()) {
                continue;
            }
            let Some(target) = objects.iter().position(|o| o.id == whole) else {
                continue;
            };
            let Some((kind, at)) = pa
                .coordinate_receptacle_object_id
                .as_ref()
                .and_then(coordinate_position)
            else {
                continue;
            };
            if let Some(parent) = nearest_of_type(objects, kind, at, target) {
                objects[target].parent = Some(parent);
                known[target] = true;
            }
        }
    }
    for i in first_pickupable..objects.len() {
        if !known[i] {
            objects[i].parent = infer_parent(objects, i);
        }
    }
    if let Some((object, recep)) = carried_inside(trajectory, objects) {
        // Inside it, wherever the data left the object's pose.
        objects[object].position = objects[recep].position;
        objects[object].parent = Some(recep);
        known[object] = true;
    }
    // Geometry may produce a cycle; cut it at its first member (not at objects leading into it).
    for i in 0..objects.len() {
        let mut seen = HashSet::new();
        let mut at = objects[i].parent;
        while let Some(p) = at {
            if p == i {
                objects[i].parent = None;
                break;
            }
            if !seen.insert(p) {
                break;
            }
            at = objects[p].parent;
        }
    }
    known
}

/// A container the expert takes from or puts into before ever opening or closing it must be
/// open (or doorless) in this episode: THOR would have refused otherwise. Where the container
/// was only a geometric guess for the object, the guess is dropped instead.
fn open_containers_the_expert_uses_without_opening(
    trajectory: &Trajectory,
    objects: &mut [SimObject],
    from_plan: &[bool],
) {
    let Some(plan) = &trajectory.plan else { return };
    let find = |objects: &[SimObject], raw: &str| objects.iter().position(|o| o.id.as_str() == raw);
    let mut decided = HashSet::new();
    let mut moved = HashSet::new();
    for low in &plan.low_actions {
        let api = &low.api_action;
        let target = api.object_id.as_deref().and_then(|raw| find(objects, raw));
        match api.action.as_str() {
            "OpenObject" | "CloseObject" => {
                decided.extend(target);
            }
            "PickupObject" => {
                let Some(i) = target.filter(|&i| moved.insert(i)) else {
                    continue;
                };
                let Some(c) = objects[i].parent.filter(|&c| objects[c].is_container()) else {
                    continue;
                };
                if from_plan[i] {
                    if decided.insert(c) {
                        objects[c].is_open = true;
                    }
                } else if !objects[c].is_open {
                    objects[i].parent = None;
                }
            }
            "PutObject" => {
                let recep = api
                    .receptacle_object_id
                    .as_deref()
                    .and_then(|raw| find(objects, raw));
                if let Some(c) = recep.filter(|&c| objects[c].is_container()) {
                    if decided.insert(c) {
                        objects[c].is_open = true;
                    }
                }
            }
            _ => {}
        }
    }
}

/// A movable-receptacle task whose expert never picks the object up but carries the movable
/// receptacle was generated with the object already inside it: the nearest object of the
/// task's class to the receptacle the expert picks up starts in it (moved there: the recorded
/// poses may leave it elsewhere). Returns (object, receptacle).
fn carried_inside(trajectory: &Trajectory, objects: &[SimObject]) -> Option<(usize, usize)> {
    let plan = trajectory.plan.as_ref()?;
    let params = trajectory.pddl_params.as_ref()?;
    if params.mrecep_target.is_empty() || params.object_sliced {
        return None;
    }
    let picked: Vec<ObjectId> = plan
        .low_actions
        .iter()
        .filter(|l| l.api_action.action == "PickupObject")
        .filter_map(|l| l.api_action.object_id.clone().map(ObjectId))
        .collect();
    if picked
        .iter()
        .any(|id| id.object_type() == params.object_target)
    {
        return None;
    }
    let id = picked
        .iter()
        .find(|id| id.object_type() == params.mrecep_target)?;
    let recep = objects.iter().position(|o| &o.id == id)?;
    let at = objects[recep].position;
    let object = objects
        .iter()
        .enumerate()
        .filter(|(_, o)| o.class.name == params.object_target)
        .map(|(i, o)| (i, distance(o.position, at)))
        .min_by(|a, b| a.1.total_cmp(&b.1))?
        .0;
    Some((object, recep))
}

/// Where the object a Slice subgoal cuts lies: in the container the expert opens just before
/// slicing, else on the nearest object of the class the preceding GotoLocation names (the
/// generator navigates to the subgoal's receptacle, docs/alfred.md §12.1).
/// Returns (object, receptacle).
fn slice_evidence(
    plan: &crate::alfred::trajectory::Plan,
    high_idx: usize,
    goto: Option<&str>,
    objects: &[SimObject],
) -> Option<(usize, usize)> {
    let lows: Vec<_> = plan
        .low_actions
        .iter()
        .filter(|l| l.high_idx == high_idx)
        .collect();
    let k = lows
        .iter()
        .position(|l| l.api_action.action == "SliceObject")?;
    let raw = lows[k].api_action.object_id.as_deref()?;
    let target = objects.iter().position(|o| o.id.as_str() == raw)?;
    let find = |raw: &str| objects.iter().position(|o| o.id.as_str() == raw);
    if let Some(prev) = k.checked_sub(1).map(|p| &lows[p].api_action) {
        if prev.action == "OpenObject" {
            return Some((target, find(prev.object_id.as_deref()?)?));
        }
    }
    // The GotoLocation may name the next subgoal's receptacle instead, so only trust an open
    // surface of that class right under the object.
    let class = classes::names().find(|n| Some(n.to_lowercase().as_str()) == goto)?;
    let at = objects[target].position;
    let parent = nearest_of_type(objects, class, at, target)?;
    let under = objects[parent]
        .aabb()
        .horizontal_distance(&nalgebra::Point3::from(at))
        <= 0.3;
    (under && !objects[parent].is_container()).then_some((target, parent))
}

/// A task that ends with the slice (pick_and_place_simple of a sliced object whose expert
/// cuts it where it lies, the last subgoal) was generated with the object already on its goal receptacle: the
/// plan's success is the evidence, so it rests on the nearest receptacle of the goal's class.
fn sliced_in_place(
    trajectory: &Trajectory,
    high_idx: usize,
    objects: &[SimObject],
) -> Option<(usize, usize)> {
    let plan = trajectory.plan.as_ref()?;
    let params = trajectory.pddl_params.as_ref()?;
    // The last subgoal, or the one before End (some plans omit End).
    let next = plan.high_pddl.iter().find(|h| h.high_idx == high_idx + 1);
    if next.is_some_and(|h| h.planner_action.action != "End") || params.parent_target.is_empty() {
        return None;
    }
    let raw = plan
        .low_actions
        .iter()
        .filter(|l| l.high_idx == high_idx)
        .find(|l| l.api_action.action == "SliceObject")?
        .api_action
        .object_id
        .as_deref()?;
    let target = objects.iter().position(|o| o.id.as_str() == raw)?;
    let parent = nearest_of_type(
        objects,
        &params.parent_target,
        objects[target].position,
        target,
    )?;
    (!objects[parent].is_container()).then_some((target, parent))
}

fn nearest_of_type(objects: &[SimObject], kind: &str, at: [f64; 3], not: usize) -> Option<usize> {
    objects
        .iter()
        .enumerate()
        .filter(|(i, o)| *i != not && o.class.name == kind && o.class.flags.receptacle)
        .map(|(i, o)| (i, distance(o.position, at)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
}

pub(crate) fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// ALFRED records no initial containment (docs/alfred.md §4.1), so: a movable receptacle the
/// object rests in; else the surface whose top is closest below it; else the smallest
/// container around it; else nothing (the floor).
fn infer_parent(objects: &[SimObject], i: usize) -> Option<usize> {
    let [x, y, z] = objects[i].position;
    let mut resting_in: Option<(usize, f64)> = None;
    let mut surface: Option<(usize, f64)> = None;
    let mut container: Option<(usize, f64)> = None;
    for (j, r) in objects.iter().enumerate() {
        if j == i || !r.class.flags.receptacle {
            continue;
        }
        let b = r.aabb();
        if r.class.flags.pickupable {
            // Movable receptacles: utensils stick out of cups and pans, and pivots sit at the
            // base or the top of a box, so the reach is both footprints and the height.
            let own = objects[i].class.half_extents()[0];
            let reach = r.class.half_extents()[0] + own + 0.03;
            let rise = r.class.size_m[1].max(0.1) + 0.05;
            let d = (x - r.position[0]).hypot(z - r.position[2]);
            // A cup does not rest in a cup: a receptacle rests only in a larger one.
            let larger = !objects[i].class.flags.receptacle
                || r.class.half_extents()[0] > objects[i].class.half_extents()[0];
            if larger
                && d <= reach
                && (y - r.position[1]).abs() <= rise
                && resting_in.is_none_or(|(_, e)| d < e)
            {
                resting_in = Some((j, d));
            }
            continue;
        }
        let margin = 0.05;
        if !(b.min.x - margin..=b.max.x + margin).contains(&x)
            || !(b.min.z - margin..=b.max.z + margin).contains(&z)
        {
            continue;
        }
        if r.is_container() {
            if (b.min.y..=b.max.y).contains(&y) {
                let volume = (b.max - b.min).product();
                if container.is_none_or(|(_, v)| volume < v) {
                    container = Some((j, volume));
                }
            }
        } else if (b.min.y - 0.05..=b.max.y + 0.4).contains(&y) {
            // Pivots differ by asset (base, centre or top), so rank by closeness to the top.
            let gap = (y - b.max.y).abs();
            if surface.is_none_or(|(_, g)| gap < g) {
                surface = Some((j, gap));
            }
        }
    }
    resting_in.or(container).or(surface).map(|(j, _)| j)
}

/// Cells the agent is known to stand on in this episode: the layout's reachable points, the
/// start, and the cells the expert walks through.
fn standing_cells(trajectory: &Trajectory, layout: &Layout, start: Pose) -> HashSet<Cell> {
    let mut cells: HashSet<Cell> = layout
        .reachable
        .iter()
        .map(|[x, z]| ((x / GRID_M).round() as i32, (z / GRID_M).round() as i32))
        .collect();
    cells.insert(start.cell);
    if let Some(plan) = &trajectory.plan {
        let mut pose = start;
        for low in &plan.low_actions {
            match low.api_action.action.as_str() {
                "MoveAhead" => {
                    pose.cell = pose.ahead();
                    cells.insert(pose.cell);
                }
                "RotateLeft" => pose.heading = (pose.heading + 3) % 4,
                "RotateRight" => pose.heading = (pose.heading + 1) % 4,
                _ => {}
            }
        }
    }
    cells
}

/// The standing cells plus their 4-neighbours where no furniture stands (docs/alfred.md §5:
/// the layouts miss cells next to reachable ones).
fn navigable_cells(standing: &HashSet<Cell>, objects: &[SimObject]) -> HashSet<Cell> {
    let furniture: Vec<Aabb> = objects
        .iter()
        .filter(|o| !o.class.flags.pickupable)
        .map(SimObject::aabb)
        .filter(|b| b.min.y <= 1.6)
        .collect();
    let mut cells = standing.clone();
    for &(x, z) in standing {
        for n in [(x + 1, z), (x - 1, z), (x, z + 1), (x, z - 1)] {
            let (px, pz) = (f64::from(n.0) * GRID_M, f64::from(n.1) * GRID_M);
            if !furniture.iter().any(|b| b.contains_xz(px, pz)) {
                cells.insert(n);
            }
        }
    }
    cells
}
