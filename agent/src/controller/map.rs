//! What the agent knows of the room, built only from its own frames and moves: free floor,
//! obstacles (from depth), cells a move bumped into, and where each class was seen.

use std::collections::{HashMap, HashSet};

use envs::geometry::{Cell, GRID_M};
use envs::{ObjectId, Observation};

/// Every how many pixels (in each direction) a frame is sampled.
const STRIDE: usize = 3;
/// Points above the floor by more than this block a cell (the agent's body starts there).
const OBSTACLE_MIN_M: f64 = 0.15;
/// Points higher than this above the floor do not block (the agent passes under).
const OBSTACLE_MAX_M: f64 = 1.8;
/// Only points this close (on each axis) to a cell's centre block it, while the agent has
/// bumped into fewer than `RELAXED_BUMPS` cells (THOR's reachable grid stands closer to
/// furniture than a whole-cell rule allows).
const OBSTACLE_CORE_M: f64 = 0.09;
const RELAXED_BUMPS: usize = 3;
/// Sampled obstacle points before a cell counts as blocked.
const OBSTACLE_POINTS: u32 = 2;
/// Depth beyond which floor points are too sparse to trust.
const FLOOR_RANGE_M: f64 = 4.0;

pub fn cell_of(x: f64, z: f64) -> Cell {
    ((x / GRID_M).round() as i32, (z / GRID_M).round() as i32)
}

/// A class seen in one cell: the mean of its points and how many were sampled.
#[derive(Clone, Copy, Debug, Default)]
struct Seen {
    sum: [f64; 3],
    points: u32,
}

impl Seen {
    fn mean(&self) -> [f64; 3] {
        let n = f64::from(self.points);
        [self.sum[0] / n, self.sum[1] / n, self.sum[2] / n]
    }
}

#[derive(Clone, Debug, Default)]
pub struct KnownMap {
    floor_y: Option<f64>,
    free: HashSet<Cell>,
    obstacle: HashMap<Cell, u32>,
    /// The obstacle points near each cell's centre only.
    obstacle_core: HashMap<Cell, u32>,
    bumped: HashSet<Cell>,
    /// Failed forward moves so far.
    bumps: usize,
    visited: HashSet<Cell>,
    /// The highest point above the floor seen in each cell (any height: lines of sight pass
    /// over counters and not through walls).
    tops: HashMap<Cell, f64>,
    /// Lower-case class → object → cell → where it was seen (an object seen again is
    /// re-filed where it is now).
    seen: HashMap<String, HashMap<ObjectId, HashMap<Cell, Seen>>>,
}

impl KnownMap {
    /// Lift the frame's sampled pixels to the world and file them as floor, obstacle and class.
    pub fn update(&mut self, obs: &Observation) {
        let f = &obs.frame;
        let cam = &obs.camera;
        self.visited.insert(obs.pose.cell);
        let (w, h) = (f.width as f64, f.height as f64);
        let mut rows: Vec<(Cell, [f64; 3], usize)> = Vec::new();
        let mut floor_min = f64::INFINITY;
        // Every STRIDE-th pixel, then every pixel of an object the sampling missed: a key
        // chain a few pixels high is still seen, as the expert sees it.
        let mut sampled = vec![false; obs.instances.len()];
        let strided = (STRIDE / 2..f.height)
            .step_by(STRIDE)
            .flat_map(|v| (STRIDE / 2..f.width).step_by(STRIDE).map(move |u| (u, v)));
        for (u, v) in strided.clone() {
            if let Some(seen) = sampled.get_mut(f.instance[v * f.width + u] as usize) {
                *seen = true;
            }
        }
        let missed = (0..f.height)
            .flat_map(|v| (0..f.width).map(move |u| (u, v)))
            .filter(|&(u, v)| {
                let inst = f.instance[v * f.width + u] as usize;
                !sampled.get(inst).copied().unwrap_or(true)
                    && obs.instances.get(inst).is_some_and(|x| x.object.is_some())
            });
        for (u, v) in strided.chain(missed) {
            let i = v * f.width + u;
            let d = f64::from(f.depth_m[i]);
            if !d.is_finite() || d <= 0.0 {
                continue;
            }
            let x = (2.0 * (u as f64 + 0.5) / w - 1.0) * cam.tan_half_fov;
            let y = (1.0 - 2.0 * (v as f64 + 0.5) / h) * cam.tan_half_fov;
            let p = cam.position + (cam.forward + cam.right * x + cam.up * y) * d;
            let inst = f.instance[i] as usize;
            if obs.instances.get(inst).is_some_and(|x| x.class == "Floor") {
                floor_min = floor_min.min(p.y);
            }
            rows.push((cell_of(p.x, p.z), [p.x, p.y, p.z], inst));
        }
        if floor_min.is_finite() {
            self.floor_y = Some(self.floor_y.map_or(floor_min, |y: f64| y.min(floor_min)));
        }
        let floor_y = self.floor_y.unwrap_or(cam.position.y - 1.575);
        let mut refiled: std::collections::HashSet<u32> = std::collections::HashSet::new();
        for (cell, p, inst) in rows {
            let Some(class) = obs.instances.get(inst).map(|x| x.class.as_str()) else {
                continue;
            };
            if class == "Floor" {
                let (dx, dz) = (p[0] - cam.position.x, p[2] - cam.position.z);
                let range = dx.hypot(dz);
                if range < FLOOR_RANGE_M {
                    // The floor is visible, so the line of sight to it is open: carve the
                    // cells under it too (the camera cannot see the floor within ~0.9 m).
                    let n = (range / (GRID_M / 2.0)).ceil() as usize;
                    for k in 0..=n {
                        let t = k as f64 / n.max(1) as f64;
                        self.free
                            .insert(cell_of(cam.position.x + dx * t, cam.position.z + dz * t));
                    }
                }
                continue;
            }
            let height = p[1] - floor_y;
            let top = self.tops.entry(cell).or_insert(height);
            *top = top.max(height);
            let core = (p[0] - f64::from(cell.0) * GRID_M).abs() <= OBSTACLE_CORE_M
                && (p[2] - f64::from(cell.1) * GRID_M).abs() <= OBSTACLE_CORE_M;
            if (OBSTACLE_MIN_M..OBSTACLE_MAX_M).contains(&height) {
                *self.obstacle.entry(cell).or_default() += 1;
                if core {
                    *self.obstacle_core.entry(cell).or_default() += 1;
                }
            }
            let Some(id) = obs.instances.get(inst).and_then(|x| x.object.clone()) else {
                continue;
            };
            {
                let cells = self
                    .seen
                    .entry(class.to_ascii_lowercase())
                    .or_default()
                    .entry(id)
                    .or_default();
                if refiled.insert(inst as u32) {
                    cells.clear();
                }
                let s = cells.entry(cell).or_default();
                for (sum, v) in s.sum.iter_mut().zip(p) {
                    *sum += v;
                }
                s.points += 1;
            }
        }
    }

    /// A forward move into `cell` failed.
    pub fn bump(&mut self, cell: Cell) {
        self.bumps += 1;
        self.bumped.insert(cell);
    }

    pub fn visit(&mut self, cell: Cell) {
        self.visited.insert(cell);
        self.bumped.remove(&cell);
    }

    pub fn is_known(&self, cell: Cell) -> bool {
        self.free.contains(&cell)
            || self.visited.contains(&cell)
            || self.obstacle.contains_key(&cell)
            || self.bumped.contains(&cell)
    }

    /// The floor's height, once a frame has shown it.
    pub fn floor_y(&self) -> Option<f64> {
        self.floor_y
    }

    /// The highest point seen in `cell`, above the floor.
    pub fn top(&self, cell: Cell) -> Option<f64> {
        self.tops.get(&cell).copied()
    }

    /// A map of free floor cells and of cells whose highest point stands `top` metres above a
    /// floor at height 0 (for tests of what reads the map).
    pub fn from_cells(free: &[Cell], tops: &[(Cell, f64)]) -> KnownMap {
        KnownMap {
            floor_y: Some(0.0),
            free: free.iter().copied().collect(),
            tops: tops.iter().copied().collect(),
            ..KnownMap::default()
        }
    }

    /// Worth a step when nothing else is left: a cell no frame has shown, or one whose floor
    /// showed beside obstacle points (a door frame's edge, a towel above) that no move has
    /// bumped into yet.
    pub fn worth_probing(&self, cell: Cell) -> bool {
        !self.traversable(cell)
            && !self.bumped.contains(&cell)
            && (!self.is_known(cell) || self.free.contains(&cell))
    }

    /// Whether the agent may plan a path through `cell`.
    pub fn traversable(&self, cell: Cell) -> bool {
        if self.bumped.contains(&cell) {
            return false;
        }
        // Obstacle points at a cell's margin (a table edge beside where the expert stands) do
        // not block it, until the agent has bumped into a few: then every point does.
        let points = if self.bumps < RELAXED_BUMPS {
            &self.obstacle_core
        } else {
            &self.obstacle
        };
        self.visited.contains(&cell)
            || (self.free.contains(&cell)
                && points.get(&cell).copied().unwrap_or(0) < OBSTACLE_POINTS)
    }

    /// Known traversable cells next to unknown ones: where exploring can learn something.
    pub fn frontiers(&self) -> Vec<Cell> {
        self.known_traversable()
            .into_iter()
            .filter(|&(x, z)| {
                [(1, 0), (-1, 0), (0, 1), (0, -1)]
                    .iter()
                    .any(|(dx, dz)| !self.is_known((x + dx, z + dz)))
            })
            .collect()
    }

    /// An object left the view for the hand: forget where it was.
    pub fn forget(&mut self, id: &ObjectId) {
        for objects in self.seen.values_mut() {
            objects.remove(id);
        }
    }

    /// Every cell the map knows, and whether a path may cross it (for pictures).
    pub fn known_cells(&self) -> Vec<(Cell, bool)> {
        let mut cells: Vec<Cell> = self
            .free
            .iter()
            .chain(&self.visited)
            .chain(self.obstacle.keys())
            .chain(&self.bumped)
            .copied()
            .collect();
        cells.sort_unstable();
        cells.dedup();
        cells
            .into_iter()
            .map(|c| (c, self.traversable(c)))
            .collect()
    }

    /// Every known traversable cell.
    pub fn known_traversable(&self) -> Vec<Cell> {
        let mut out: Vec<Cell> = self
            .free
            .iter()
            .chain(&self.visited)
            .copied()
            .filter(|&c| self.traversable(c))
            .collect();
        out.sort_unstable();
        out.dedup();
        out
    }

    /// Where objects of `class` (any case), other than `exclude`, were seen: the mean point
    /// per cell, best-supported first.
    pub fn class_points(&self, class: &str, exclude: &[ObjectId]) -> Vec<[f64; 3]> {
        let Some(objects) = self.seen.get(&class.to_ascii_lowercase()) else {
            return Vec::new();
        };
        let mut v: Vec<(Cell, Seen)> = objects
            .iter()
            .filter(|(id, _)| !exclude.contains(id))
            .flat_map(|(_, cells)| cells.iter().map(|(c, s)| (*c, *s)))
            .collect();
        v.sort_by(|a, b| b.1.points.cmp(&a.1.points).then(a.0.cmp(&b.0)));
        v.into_iter().map(|(_, s)| s.mean()).collect()
    }

    /// The objects of `class` (any case) seen so far, sorted.
    pub fn objects_of(&self, class: &str) -> Vec<ObjectId> {
        let mut v: Vec<ObjectId> = self
            .seen
            .get(&class.to_ascii_lowercase())
            .map(|o| o.keys().cloned().collect())
            .unwrap_or_default();
        v.sort();
        v
    }

    /// Where an object was seen, cell by cell: the mean point per cell, sorted by cell.
    pub fn object_points(&self, id: &ObjectId) -> Vec<[f64; 3]> {
        let Some(cells) = self.seen.values().find_map(|objects| objects.get(id)) else {
            return Vec::new();
        };
        let mut v: Vec<(Cell, Seen)> = cells.iter().map(|(c, s)| (*c, *s)).collect();
        v.sort_by_key(|(c, _)| *c);
        v.into_iter().map(|(_, s)| s.mean()).collect()
    }

    /// Where an object was last seen: the mean of its sampled points.
    pub fn object_position(&self, id: &ObjectId) -> Option<[f64; 3]> {
        let cells = self.seen.values().find_map(|objects| objects.get(id))?;
        let (mut sum, mut n) = ([0.0; 3], 0.0);
        for s in cells.values() {
            for (a, b) in sum.iter_mut().zip(s.sum) {
                *a += b;
            }
            n += f64::from(s.points);
        }
        (n > 0.0).then(|| [sum[0] / n, sum[1] / n, sum[2] / n])
    }

    /// Classes seen so far (lower-case), sorted.
    pub fn seen_classes(&self) -> Vec<&str> {
        let mut v: Vec<&str> = self.seen.keys().map(String::as_str).collect();
        v.sort_unstable();
        v
    }

    pub fn has_seen(&self, class: &str) -> bool {
        self.seen.contains_key(&class.to_ascii_lowercase())
    }
}
