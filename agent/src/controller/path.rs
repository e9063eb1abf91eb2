//! Shortest action sequences on the 0.25 m grid: breadth-first search over (cell, heading)
//! with MoveAhead, RotateLeft and RotateRight, each one step.

use std::collections::{HashMap, VecDeque};

use envs::geometry::Cell;
use envs::{Action, Pose};

/// A grid state: cell and heading (0 = +z, 1 = +x, 2 = −z, 3 = −x).
pub type State = (Cell, u8);

pub fn ahead((x, z): Cell, heading: u8) -> Cell {
    match heading {
        0 => (x, z + 1),
        1 => (x + 1, z),
        2 => (x, z - 1),
        _ => (x - 1, z),
    }
}

/// The actions from `start` to the nearest state `is_goal` accepts, moving only through cells
/// `free` accepts; `None` when no goal is reachable within `max_states` expansions.
pub fn shortest_path(
    start: &Pose,
    free: impl Fn(Cell) -> bool,
    is_goal: impl Fn(State) -> bool,
    max_states: usize,
) -> Option<Vec<Action>> {
    let s0: State = (start.cell, start.heading);
    let mut parent: HashMap<State, (State, Action)> = HashMap::new();
    let mut queue = VecDeque::from([s0]);
    parent.insert(s0, (s0, Action::RotateLeft));
    while let Some(s) = queue.pop_front() {
        if is_goal(s) {
            let mut actions = Vec::new();
            let mut cur = s;
            while cur != s0 {
                let (prev, a) = parent[&cur].clone();
                actions.push(a);
                cur = prev;
            }
            actions.reverse();
            return Some(actions);
        }
        if parent.len() > max_states {
            return None;
        }
        let (cell, h) = s;
        let next = [
            ((ahead(cell, h), h), Action::MoveAhead),
            ((cell, (h + 3) % 4), Action::RotateLeft),
            ((cell, (h + 1) % 4), Action::RotateRight),
        ];
        for (n, a) in next {
            if a == Action::MoveAhead && !free(n.0) {
                continue;
            }
            if let std::collections::hash_map::Entry::Vacant(e) = parent.entry(n) {
                e.insert((s, a));
                queue.push_back(n);
            }
        }
    }
    None
}

/// The signed angle in degrees (−180 to 180) between `heading` and the direction `(dx, dz)`.
pub fn off_heading_deg(dx: f64, dz: f64, heading: u8) -> f64 {
    (dx.atan2(dz).to_degrees() - f64::from(heading) * 90.0 + 540.0).rem_euclid(360.0) - 180.0
}

/// The heading that best faces `(dx, dz)`.
pub fn heading_towards(dx: f64, dz: f64) -> u8 {
    // atan2(x, z): 0° faces +z, 90° faces +x.
    let deg = dx.atan2(dz).to_degrees().rem_euclid(360.0);
    ((deg / 90.0).round() as i64).rem_euclid(4) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(cell: Cell, heading: u8) -> Pose {
        Pose {
            cell,
            heading,
            ..Pose::default()
        }
    }

    #[test]
    fn paths_go_around_walls_and_are_shortest() {
        // A 5×5 room with a wall at x = 2 except a gap at z = 4.
        let free = |(x, z): Cell| (0..5).contains(&x) && (0..5).contains(&z) && (x != 2 || z == 4);
        let goal = |s: State| s.0 == (4, 0);
        let path = shortest_path(&pose((0, 0), 0), free, goal, 10_000).unwrap();
        // Up 4, turn right, across 4, turn right, down 4: 14 actions.
        assert_eq!(path.len(), 14);
        let mut p = pose((0, 0), 0);
        for a in &path {
            match a {
                Action::MoveAhead => {
                    p.cell = ahead(p.cell, p.heading);
                    assert!(free(p.cell), "walked into {:?}", p.cell);
                }
                Action::RotateLeft => p.heading = (p.heading + 3) % 4,
                Action::RotateRight => p.heading = (p.heading + 1) % 4,
                other => panic!("unexpected {other:?}"),
            }
        }
        assert_eq!(p.cell, (4, 0));
    }

    #[test]
    fn goals_can_demand_a_heading_and_unreachable_ones_give_none() {
        let free = |(x, z): Cell| (0..3).contains(&x) && z == 0;
        let to_heading = shortest_path(&pose((0, 0), 0), free, |s| s == ((2, 0), 3), 100).unwrap();
        // Turn right, two steps, turn twice to face −x.
        assert_eq!(to_heading.len(), 5);
        assert!(shortest_path(&pose((0, 0), 0), free, |s| s.0 == (0, 5), 100).is_none());
        assert_eq!(
            shortest_path(&pose((1, 0), 2), free, |s| s.0 == (1, 0), 100),
            Some(vec![])
        );
    }

    #[test]
    fn headings_follow_unity_axes() {
        assert_eq!(heading_towards(0.0, 1.0), 0);
        assert_eq!(heading_towards(1.0, 0.1), 1);
        assert_eq!(heading_towards(0.0, -1.0), 2);
        assert_eq!(heading_towards(-1.0, 0.3), 3);
    }
}
