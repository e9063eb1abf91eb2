//! What the agent sees and what stops its rays: the room's floor and walls, the scene's solids
//! to draw, the bodies for ray-cast visibility, and the earlier render-based rule (an object is
//! visible when one of its pixels lies within reach).

use std::collections::HashSet;
use std::sync::{Mutex, MutexGuard};

use nalgebra::Point3;

use super::collision::{Body, Collider, Geometry};
use super::scene::SimObject;
use crate::geometry::{Camera, Cell, GRID_M, REACH_M};
use crate::render::{
    self, Faces, Frame, Quad, Renderer, Solid, FIRST_OBJECT, INSTANCE_FLOOR, INSTANCE_WALL,
};

/// Wall height; THOR's rooms are about 2.5–3 m tall.
const WALL_M: f64 = 2.7;
const FLOOR_COLOR: [u8; 3] = [150, 135, 118];
const WALL_COLOR: [u8; 3] = [205, 200, 188];

/// The floor (one quad under the whole plan) and walls around the room's cells: the navigable
/// cells plus every cell an object's footprint touches (at the scene's start), grown by one cell and with enclosed holes
/// filled (cells under furniture are neither navigable nor always covered by our footprints), so
/// walls stand only at the outer edge and never cut furniture.
pub fn room(navigable: &HashSet<Cell>, objects: &[SimObject]) -> Vec<Quad> {
    let mut cells = navigable.clone();
    for o in objects {
        let b = o.aabb();
        let lo = |v: f64| (v / GRID_M + 0.5).floor() as i32;
        let hi = |v: f64| (v / GRID_M - 0.5).ceil() as i32;
        for x in lo(b.min.x).min(hi(b.max.x))..=hi(b.max.x).max(lo(b.min.x)) {
            for z in lo(b.min.z).min(hi(b.max.z))..=hi(b.max.z).max(lo(b.min.z)) {
                cells.insert((x, z));
            }
        }
    }
    let grown: HashSet<Cell> = cells
        .iter()
        .flat_map(|&(x, z)| [(x, z), (x + 1, z), (x - 1, z), (x, z + 1), (x, z - 1)])
        .collect();
    let cells = fill_holes(grown);
    let mut quads = Vec::new();
    let Some(&(x0, z0)) = cells.iter().next() else {
        return quads;
    };
    let (mut min, mut max) = ((x0, z0), (x0, z0));
    for &(x, z) in &cells {
        min = (min.0.min(x), min.1.min(z));
        max = (max.0.max(x), max.1.max(z));
    }
    let edge = |i: i32| (f64::from(i) - 0.5) * GRID_M;
    let (fx0, fz0, fx1, fz1) = (
        edge(min.0) - 1.0,
        edge(min.1) - 1.0,
        edge(max.0 + 1) + 1.0,
        edge(max.1 + 1) + 1.0,
    );
    quads.push(Quad {
        corners: [
            Point3::new(fx0, 0.0, fz0),
            Point3::new(fx1, 0.0, fz0),
            Point3::new(fx1, 0.0, fz1),
            Point3::new(fx0, 0.0, fz1),
        ],
        instance: INSTANCE_FLOOR,
        color: FLOOR_COLOR,
    });
    // Walls on cell edges with a room cell on one side only, merged into runs along each line.
    let mut segments: Vec<(bool, i32, i32)> = Vec::new(); // (along x?, line, start cell)
    for &(x, z) in &cells {
        if !cells.contains(&(x, z - 1)) {
            segments.push((true, z, x));
        }
        if !cells.contains(&(x, z + 1)) {
            segments.push((true, z + 1, x));
        }
        if !cells.contains(&(x - 1, z)) {
            segments.push((false, x, z));
        }
        if !cells.contains(&(x + 1, z)) {
            segments.push((false, x + 1, z));
        }
    }
    segments.sort_unstable();
    segments.dedup();
    let mut i = 0;
    while i < segments.len() {
        let (along_x, line, start) = segments[i];
        let mut end = start;
        while i + 1 < segments.len() && segments[i + 1] == (along_x, line, end + 1) {
            end += 1;
            i += 1;
        }
        let (a, b, l) = (edge(start), edge(end + 1), edge(line));
        let (p, q) = if along_x {
            (Point3::new(a, 0.0, l), Point3::new(b, 0.0, l))
        } else {
            (Point3::new(l, 0.0, a), Point3::new(l, 0.0, b))
        };
        quads.push(Quad {
            corners: [
                p,
                q,
                q + nalgebra::Vector3::y() * WALL_M,
                p + nalgebra::Vector3::y() * WALL_M,
            ],
            instance: INSTANCE_WALL,
            color: WALL_COLOR,
        });
        i += 1;
    }
    quads
}

/// `cells` plus every cell it encloses: what a flood from outside its bounding box cannot reach.
fn fill_holes(cells: HashSet<Cell>) -> HashSet<Cell> {
    let Some(&first) = cells.iter().next() else {
        return cells;
    };
    let (mut min, mut max) = (first, first);
    for &(x, z) in &cells {
        min = (min.0.min(x), min.1.min(z));
        max = (max.0.max(x), max.1.max(z));
    }
    let (min, max) = ((min.0 - 1, min.1 - 1), (max.0 + 1, max.1 + 1));
    let mut outside = HashSet::from([min]);
    let mut stack = vec![min];
    while let Some((x, z)) = stack.pop() {
        for n in [(x + 1, z), (x - 1, z), (x, z + 1), (x, z - 1)] {
            let in_box = (min.0..=max.0).contains(&n.0) && (min.1..=max.1).contains(&n.1);
            if in_box && !cells.contains(&n) && outside.insert(n) {
                stack.push(n);
            }
        }
    }
    (min.0..=max.0)
        .flat_map(|x| (min.1..=max.1).map(move |z| (x, z)))
        .filter(|c| !outside.contains(c))
        .collect()
}

/// The solids to draw, receptacles before their contents, each drawn over its receptacles.
/// `hidden(i)` leaves out held, sliced-away and shut-in objects.
pub fn solids(
    objects: &[SimObject],
    ancestors: impl Fn(usize) -> Vec<usize>,
    hidden: impl Fn(usize) -> bool,
) -> Vec<Solid> {
    let mut order: Vec<(usize, Vec<usize>)> = (0..objects.len())
        .filter(|&i| !hidden(i))
        .map(|i| (i, ancestors(i)))
        .collect();
    order.sort_by_key(|(i, a)| (a.len(), *i));
    // Furniture does not hide what stands on or in it, whatever the parent guess says: an object
    // is also drawn over every static object (but a closed container) its box touches — a
    // basin inside its sink, a lamp on a desk, a bowl on a shelf.
    let furniture: Vec<usize> = order
        .iter()
        .map(|(i, _)| *i)
        .filter(|&j| {
            let f = &objects[j];
            !f.class.flags.pickupable && (!f.is_container() || f.is_open)
        })
        .collect();
    order
        .into_iter()
        .map(|(i, mut a)| {
            let o = &objects[i];
            let b = o.aabb();
            for &j in &furniture {
                if j != i && !a.contains(&j) && objects[j].aabb().intersects(&b) {
                    a.push(j);
                }
            }
            Solid {
                aabb: o.aabb(),
                instance: FIRST_OBJECT + i as u32,
                color: render::class_color(o.class.name),
                faces: if o.is_container() && o.is_open {
                    Faces::Inside
                } else {
                    Faces::Outside
                },
                over: a.into_iter().map(|j| FIRST_OBJECT + j as u32).collect(),
            }
        })
        .collect()
}

/// Furniture that holds things on its top and is open underneath (THOR's colliders are a top
/// and legs): it blocks rays only with this top slab of its box.
const SLAB_M: f64 = 0.05;
const SLAB_CLASSES: [&str; 4] = ["Table", "Desk", "CounterTop", "Shelf"];

/// The bodies that stop rays: the walls, and every object that is drawn (not held, sliced
/// away or shut in), open containers as shells and tables, desks, counters and shelves by
/// their tops.
pub fn bodies(room: &[Quad], objects: &[SimObject], hidden: impl Fn(usize) -> bool) -> Vec<Body> {
    let mut bodies: Vec<Body> = Geometry::walls(room, INSTANCE_WALL).collect();
    for (i, o) in objects.iter().enumerate().filter(|&(i, _)| !hidden(i)) {
        let mut aabb = o.aabb();
        let f = o.class.flags;
        let slab = !f.pickupable
            && f.receptacle
            && !f.openable
            && SLAB_CLASSES.iter().any(|c| o.class.name.ends_with(c));
        if slab {
            aabb.min.y = aabb.min.y.max(aabb.max.y - SLAB_M);
        }
        bodies.push(Body {
            aabb,
            collider: if o.is_container() && o.is_open {
                Collider::Shell
            } else {
                Collider::Solid
            },
            owner: Some(i),
        });
    }
    bodies
}

/// Depth slack of the sample-point test: boxes are guesses, so a point counts as seen unless
/// something lies clearly in front of it.
const DEPTH_SLACK_M: f32 = 0.15;

/// Whether a 3×3×3 grid of points on `aabb` has one within reach, in the frame, and not hidden
/// (AI2-THOR's visibility points, with tolerances): a point is hidden only by a surface more
/// than the slack in front of it that `blocks` — the caller exempts objects next to the target,
/// whose guessed boxes may overlap it where THOR's meshes do not.
pub fn sample_seen(
    frame: &Frame,
    camera: &Camera,
    aabb: &crate::geometry::Aabb,
    blocks: impl Fn(u32) -> bool,
) -> bool {
    let (w, h) = (frame.width as f64, frame.height as f64);
    let t = [0.0, 0.5, 1.0];
    t.iter().any(|&fx| {
        t.iter().any(|&fy| {
            t.iter().any(|&fz| {
                let p = Point3::new(
                    aabb.min.x + fx * (aabb.max.x - aabb.min.x),
                    aabb.min.y + fy * (aabb.max.y - aabb.min.y),
                    aabb.min.z + fz * (aabb.max.z - aabb.min.z),
                );
                if (p.x - camera.position.x).hypot(p.z - camera.position.z) > REACH_M {
                    return false;
                }
                let Some((u, v)) = camera.project(&p, w) else {
                    return false;
                };
                if !(0.0..w).contains(&u) || !(0.0..h).contains(&v) {
                    return false;
                }
                let depth = camera.camera_from_world(&p).z as f32;
                let k = v as usize * frame.width + u as usize;
                depth <= frame.depth_m[k] + DEPTH_SLACK_M || !blocks(frame.instance[k])
            })
        })
    })
}

/// Per object: whether one of its pixels lies within [`REACH_M`] (horizontally) of the camera.
pub fn within_reach(frame: &Frame, camera: &Camera, objects: usize) -> Vec<bool> {
    let mut seen = vec![false; objects];
    let focal = frame.width as f64 / 2.0 / camera.tan_half_fov;
    let (cx, cy) = (frame.width as f64 / 2.0, frame.height as f64 / 2.0);
    for (i, (&inst, &depth)) in frame.instance.iter().zip(&frame.depth_m).enumerate() {
        let Some(k) = inst.checked_sub(FIRST_OBJECT).map(|k| k as usize) else {
            continue;
        };
        if k >= objects || seen[k] || !depth.is_finite() {
            continue;
        }
        let (u, v) = (
            (i % frame.width) as f64 + 0.5,
            (i / frame.width) as f64 + 0.5,
        );
        let d = f64::from(depth);
        let ray =
            camera.right * ((u - cx) / focal) + camera.up * ((cy - v) / focal) + camera.forward;
        let offset = ray * d;
        seen[k] = offset.x.hypot(offset.z) <= REACH_M;
    }
    seen
}

/// Per-simulator render buffers and the last visibility result. Behind a mutex (uncontended:
/// one simulator per worker) so the simulator stays `Sync`; a clone starts empty.
#[derive(Debug, Default)]
pub struct Scratch(Mutex<ScratchData>);

#[derive(Debug, Default)]
pub struct ScratchData {
    pub renderer: Renderer,
    /// (state version, per object: a pixel within reach).
    pub seen: Option<(u64, Vec<bool>)>,
    /// The state version whose egocentric view `renderer` holds: visibility and observation
    /// render the same frame, so the second one reuses it.
    pub rendered: Option<u64>,
    /// The collision geometry of a state version (ray visibility).
    pub geometry: Option<(u64, Geometry)>,
}

impl Scratch {
    pub fn lock(&self) -> MutexGuard<'_, ScratchData> {
        crate::sync::lock(&self.0)
    }
}

impl Clone for Scratch {
    fn clone(&self) -> Self {
        Scratch::default()
    }
}
