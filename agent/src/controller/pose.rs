//! Where to stand to act on something: the interaction-pose search on the controller's own map,
//! as ALFRED's expert chooses its poses on the reachable grid and HLSM on its voxel map. Every
//! pose the agent can reach (cell, heading, horizon) within reach of the target is scored by how
//! many of the target's observed points it would see: in the image away from its edges, within
//! reach of the camera, with an open line of sight over the heights the map has seen. The best
//! first; a shorter walk breaks ties, then a level look.

use std::collections::{HashMap, HashSet, VecDeque};

use envs::geometry::{Cell, GRID_M, HORIZON_MAX_DEG, HORIZON_MIN_DEG, REACH_M};

use super::map::KnownMap;
use super::path::ahead;

/// A pose to act from: where to stand, which way to face, how far to look down (degrees).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ActPose {
    pub cell: Cell,
    pub heading: u8,
    pub horizon: i32,
}

/// A pose and what it would show.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scored {
    pub pose: ActPose,
    /// Target points in view, in reach and in sight.
    pub seen: usize,
    /// Cells walked to get there.
    pub steps: usize,
}

/// The camera's eye: its height above the floor and tan of half the field of view.
#[derive(Clone, Copy, Debug)]
pub struct Eye {
    pub height_m: f64,
    pub tan_half_fov: f64,
}

/// Points this close to the image's edge count as out of view (an object cut by the edge is
/// hard to mask and to act on).
const EDGE_MARGIN: f64 = 0.12;
/// The last stretch of a line of sight (the target's own points, the receptacle it is in) does
/// not block it: this much, or a third of a short line. Nor does the first (the agent's cell).
const NEAR_TARGET_M: f64 = 0.3;
const NEAR_EYE_M: f64 = 0.15;
/// A line of sight passes a cell whose highest point is at most this far above it.
const SIGHT_SLACK_M: f64 = 0.05;
/// Reach kept short of the simulator's 1.5 m, for an object whose points lie past its centre.
const REACH_KEPT_M: f64 = REACH_M - 0.1;

/// Every pose reachable from `start` (over cells the map lets a path cross) that sees at least
/// one of `targets` (world points), best first, leaving out `tried`.
pub fn ranked_poses(
    map: &KnownMap,
    start: Cell,
    eye: Eye,
    targets: &[[f64; 3]],
    tried: &HashSet<ActPose>,
) -> Vec<Scored> {
    let Some(floor) = map.floor_y() else {
        return Vec::new();
    };
    if targets.is_empty() {
        return Vec::new();
    }
    let near = |c: Cell| {
        let (x, z) = centre(c);
        targets
            .iter()
            .any(|p| (p[0] - x).hypot(p[2] - z) <= REACH_KEPT_M)
    };
    let mut out = Vec::new();
    for (cell, steps) in reachable(map, start) {
        if !near(cell) {
            continue;
        }
        for heading in 0..4u8 {
            for horizon in (HORIZON_MIN_DEG..=HORIZON_MAX_DEG).step_by(15) {
                let pose = ActPose {
                    cell,
                    heading,
                    horizon,
                };
                if tried.contains(&pose) {
                    continue;
                }
                let seen = targets
                    .iter()
                    .filter(|p| sees(map, floor, eye, pose, p))
                    .count();
                if seen > 0 {
                    out.push(Scored { pose, seen, steps });
                }
            }
        }
    }
    out.sort_by(|a, b| {
        b.seen
            .cmp(&a.seen)
            .then(a.steps.cmp(&b.steps))
            .then(
                (a.pose.horizon - 30)
                    .abs()
                    .cmp(&(b.pose.horizon - 30).abs()),
            )
            .then(a.pose.cell.cmp(&b.pose.cell))
            .then(a.pose.heading.cmp(&b.pose.heading))
    });
    out
}

fn centre(c: Cell) -> (f64, f64) {
    (f64::from(c.0) * GRID_M, f64::from(c.1) * GRID_M)
}

/// Cells a path can reach from `start`, with the number of moves to each.
fn reachable(map: &KnownMap, start: Cell) -> Vec<(Cell, usize)> {
    let mut dist: HashMap<Cell, usize> = HashMap::from([(start, 0)]);
    let mut queue = VecDeque::from([start]);
    while let Some(c) = queue.pop_front() {
        let d = dist[&c];
        for h in 0..4 {
            let n = ahead(c, h);
            if !dist.contains_key(&n) && map.traversable(n) {
                dist.insert(n, d + 1);
                queue.push_back(n);
            }
        }
    }
    let mut v: Vec<(Cell, usize)> = dist.into_iter().collect();
    v.sort_unstable();
    v
}

/// Whether the camera at `pose` would see point `p`: in the image, within reach, in sight.
fn sees(map: &KnownMap, floor: f64, eye: Eye, pose: ActPose, p: &[f64; 3]) -> bool {
    let (cx, cz) = centre(pose.cell);
    let (dx, dz) = (p[0] - cx, p[2] - cz);
    let reach = dx.hypot(dz);
    if reach > REACH_KEPT_M {
        return false;
    }
    // Heading 0 faces +z, 1 faces +x; right of the heading is (f.z, −f.x) (Unity's left hand).
    let (fx, fz) =
        [(0.0, 1.0), (1.0, 0.0), (0.0, -1.0), (-1.0, 0.0)][usize::from(pose.heading % 4)];
    let (ahead_m, right_m) = (dx * fx + dz * fz, dx * fz - dz * fx);
    let up_m = (p[1] - floor) - eye.height_m;
    let pitch = f64::from(pose.horizon).to_radians();
    let depth = ahead_m * pitch.cos() - up_m * pitch.sin();
    if depth <= 0.05 {
        return false;
    }
    let up_cam = ahead_m * pitch.sin() + up_m * pitch.cos();
    let limit = (1.0 - EDGE_MARGIN) * eye.tan_half_fov * depth;
    if right_m.abs() > limit || up_cam.abs() > limit {
        return false;
    }
    in_sight(
        map,
        eye.height_m,
        (cx, cz),
        (p[0], p[1] - floor, p[2]),
        reach,
    )
}

/// Whether the line from the eye (at `eye_m` above the floor over `from`) to `to` (x, height
/// above the floor, z) passes over every cell's highest point.
fn in_sight(map: &KnownMap, eye_m: f64, from: (f64, f64), to: (f64, f64, f64), reach: f64) -> bool {
    let step = GRID_M / 3.0;
    let mut t = NEAR_EYE_M;
    while t < reach - NEAR_TARGET_M.min(reach / 3.0) {
        let f = t / reach;
        let (x, z) = (from.0 + (to.0 - from.0) * f, from.1 + (to.2 - from.1) * f);
        let height = eye_m + (to.1 - eye_m) * f;
        if map
            .top(super::map::cell_of(x, z))
            .is_some_and(|top| top > height + SIGHT_SLACK_M)
        {
            return false;
        }
        t += step;
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    /// THOR's agent: the camera 1.575 m above the floor, a 60° field of view.
    const EYE: Eye = Eye {
        height_m: 1.575,
        tan_half_fov: 0.577_350_269,
    };

    /// Free floor over x in 0..=w, z in 0..=d (cells), and the given tops.
    fn room(w: i32, d: i32, tops: &[(Cell, f64)]) -> KnownMap {
        let free: Vec<Cell> = (0..=w)
            .flat_map(|x| (0..=d).map(move |z| (x, z)))
            .filter(|c| !tops.iter().any(|(t, h)| t == c && *h > 0.15))
            .collect();
        KnownMap::from_cells(&free, tops)
    }

    fn best(map: &KnownMap, start: Cell, target: [f64; 3]) -> Scored {
        ranked_poses(map, start, EYE, &[target], &HashSet::new())[0]
    }

    #[test]
    fn a_high_shelf_is_looked_up_to_and_the_floor_looked_down_at() {
        let map = room(8, 8, &[]);
        // A shelf 2.1 m up, 0.75 m ahead of the agent: 35° above level, in the image (±30°,
        // less the margin) only at horizons −15 and −30; −15 is the nearer to the start's 30.
        let shelf = best(&map, (4, 0), [1.0, 2.1, 0.75]);
        assert_eq!(
            (shelf.pose.cell, shelf.pose.horizon),
            ((4, 0), -15),
            "{shelf:?}"
        );
        // On the floor 0.75 m ahead: 64° below level, in the image only at 45 and 60.
        let floor = best(&map, (4, 0), [1.0, 0.05, 0.75]);
        assert_eq!(
            (floor.pose.cell, floor.pose.horizon),
            ((4, 0), 45),
            "{floor:?}"
        );
        // Both face it.
        assert_eq!((shelf.pose.heading, floor.pose.heading), (0, 0));
    }

    #[test]
    fn a_point_behind_a_tall_cabinet_is_seen_from_the_open_side_only() {
        // A counter 0.9 m high at cells x 3..=5, z 4; the target on its middle at 0.95 m. South
        // of it (z = 3) a cabinet 2 m high runs from x 0 to 6; the agent can walk round its
        // east end (x 7, 8). Nothing south of the cabinet sees over it.
        let mut tops: Vec<(Cell, f64)> = (3..=5).map(|x| ((x, 4), 0.9)).collect();
        tops.extend((0..=6).map(|x| ((x, 3), 2.0)));
        let map = room(8, 8, &tops);
        let target = [4.0 * GRID_M, 0.95, 4.0 * GRID_M + 0.05];
        let from_south = ranked_poses(&map, (4, 0), EYE, &[target], &HashSet::new());
        assert!(!from_south.is_empty());
        let south: Vec<&Scored> = from_south.iter().filter(|s| s.pose.cell.1 <= 2).collect();
        assert!(south.is_empty(), "{:?}", south.first());
        // So the agent, starting south, is sent round to the open side.
        assert!(from_south[0].pose.cell.1 >= 4, "{:?}", from_south[0]);
        // Without the cabinet, the nearest poses are to the south, and the best is one of them.
        let open = room(8, 8, &tops[..3]);
        let ranked = ranked_poses(&open, (4, 0), EYE, &[target], &HashSet::new());
        assert!(ranked[0].pose.cell.1 <= 3, "{:?}", ranked[0]);
    }

    #[test]
    fn a_failed_pose_gives_way_to_the_next_best() {
        let map = room(8, 8, &[]);
        let target = [1.0, 0.9, 1.5];
        let first = best(&map, (4, 0), target);
        let tried = HashSet::from([first.pose]);
        let next = ranked_poses(&map, (4, 0), EYE, &[target], &tried);
        assert!(!next.is_empty());
        assert_ne!(next[0].pose, first.pose);
        assert!(next[0].seen <= first.seen);
        // Trying every pose leaves none.
        let all: HashSet<ActPose> = ranked_poses(&map, (4, 0), EYE, &[target], &HashSet::new())
            .into_iter()
            .map(|s| s.pose)
            .collect();
        assert!(ranked_poses(&map, (4, 0), EYE, &[target], &all).is_empty());
    }

    #[test]
    fn nothing_beyond_reach_or_unreachable_is_offered() {
        // The target 3 m from every cell the agent can reach: walls (blocked cells) cut the
        // room at z = 3, and the target lies beyond them.
        let tops: Vec<(Cell, f64)> = (0..=8).map(|x| ((x, 3), 2.5)).collect();
        let map = room(8, 8, &tops);
        let ranked = ranked_poses(
            &map,
            (4, 0),
            EYE,
            &[[1.0, 0.9, 8.0 * GRID_M]],
            &HashSet::new(),
        );
        assert!(ranked.is_empty(), "{:?}", ranked.first());
    }
}
