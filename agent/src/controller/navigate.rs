//! Walking: a standing pose near the target from which it is in reach and in view, the
//! shortest known path to it (re-planned after every action), frontier exploration with
//! look-arounds while the class is unseen, and the camera tilted onto the target.

use std::collections::HashSet;

use envs::geometry::{Cell, GRID_M, HORIZON_MAX_DEG, HORIZON_MIN_DEG};
use envs::{Action, Env, ObjectId};

use super::path::{heading_towards, off_heading_deg, shortest_path};
use super::{mask, Acted, Body, FrameSink, StepFailure};
use super::{LOOK_SPACING, NAV_BUDGET, PROBES, SEARCH_STATES, STAND_MAX_M, STAND_MIN_M};

impl<E: Env + ?Sized, S: FrameSink> Body<'_, E, S> {
    /// The heading from which `cell` is a standing cell for the nearest target point under
    /// `tier` (0: close and head-on, 1: within reach and roughly ahead).
    pub(super) fn stand_heading(cell: Cell, targets: &[[f64; 3]], tier: usize) -> Option<u8> {
        let (x, z) = (f64::from(cell.0) * GRID_M, f64::from(cell.1) * GRID_M);
        let p = targets.iter().min_by(|a, b| {
            let d = |p: &[f64; 3]| (p[0] - x).hypot(p[2] - z);
            d(a).total_cmp(&d(b))
        })?;
        let (dx, dz) = (p[0] - x, p[2] - z);
        let d = dx.hypot(dz);
        let h = heading_towards(dx, dz);
        let off = off_heading_deg(dx, dz, h);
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
        self.navigate_to(class, avoid, &[], false)
    }

    /// [`Body::navigate`], leaving `also` out of the targets, and the objects this agent has
    /// placed unless `to_placed` (save one just put down, to be taken back).
    pub(super) fn navigate_to(
        &mut self,
        class: &str,
        avoid: &HashSet<Cell>,
        also: &[ObjectId],
        to_placed: bool,
    ) -> anyhow::Result<Result<(), StepFailure>> {
        let class = mask::frame_class(class);
        for _ in 0..NAV_BUDGET {
            let exclude: Vec<ObjectId> = self
                .placed
                .iter()
                .map(|(p, _)| p)
                .filter(|p| !to_placed && Some(*p) != self.recent_put.as_ref())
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
                        None => match self.probe_action() {
                            Some(a) => a,
                            None => return Ok(Err(StepFailure::NotFound(class))),
                        },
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
    pub(super) fn approach_action(
        &self,
        targets: &[[f64; 3]],
        avoid: &HashSet<Cell>,
    ) -> Option<Action> {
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

    /// Nothing left to explore or approach: step into the nearest cell the map cannot rule out
    /// ([`KnownMap::worth_probing`]: a corridor no frame showed the floor of, a doorway with
    /// an obstacle point at its edge); a bump files it as blocked, so each is tried once.
    /// A move that fails counts against the episode's failures: at most [`PROBES`] of them.
    pub(super) fn probe_action(&mut self) -> Option<Action> {
        if self.probes >= PROBES {
            return None;
        }
        let map = &self.map;
        let path = shortest_path(
            &self.obs.pose,
            |c| map.traversable(c),
            |(c, h)| map.worth_probing(super::path::ahead(c, h)),
            SEARCH_STATES,
        )?;
        let a = path.into_iter().next().unwrap_or(Action::MoveAhead);
        if a == Action::MoveAhead {
            self.probes += 1;
        }
        Some(a)
    }

    /// The next exploring action: look around where we stand (once per cell), else walk to
    /// the nearest frontier not yet looked around from; `None` when nothing is left.
    pub(super) fn explore_action(&mut self) -> anyhow::Result<Option<Action>> {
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
            // Three quarter turns show all four headings (the first was in view already).
            for _ in 0..2 {
                if let Acted::OutOfBudget = self.act(Action::RotateRight)? {
                    return Ok(None);
                }
            }
            return Ok(Some(Action::RotateRight));
        }
        // Away from where we already looked around.
        let goals = self.exploring_goals(LOOK_SPACING);
        let map = &self.map;
        let path = shortest_path(
            &self.obs.pose,
            |c| map.traversable(c),
            |(c, _)| goals.contains(&c),
            SEARCH_STATES,
        );
        match path {
            Some(p) if !p.is_empty() => Ok(Some(p[0].clone())),
            // At a goal already (it was looked from), or none reachable: nothing to walk to.
            _ => Ok(None),
        }
    }

    /// Frontiers more than `spacing` cells from every look-around; failing those, any known
    /// cell that far from them (a look-around there may still see new things).
    fn exploring_goals(&self, spacing: i32) -> HashSet<Cell> {
        let far = |c: &Cell| {
            self.looked
                .iter()
                .all(|l| (l.0 - c.0).abs().max((l.1 - c.1).abs()) > spacing)
        };
        let frontiers: HashSet<Cell> = self
            .map
            .frontiers()
            .into_iter()
            .filter(|c| far(c))
            .collect();
        if !frontiers.is_empty() {
            return frontiers;
        }
        self.map
            .known_traversable()
            .into_iter()
            .filter(|c| far(c))
            .collect()
    }

    /// Tilt the camera towards the nearest target point.
    pub(super) fn aim(&mut self, targets: &[[f64; 3]]) -> anyhow::Result<()> {
        self.aim_until(targets, |_| false).map(|_| ())
    }

    /// [`Body::aim`], stopping at the first horizon whose frame `enough` accepts (a faucet
    /// turned on cleans only a basin still in view); whether one did.
    pub(super) fn aim_until(
        &mut self,
        targets: &[[f64; 3]],
        enough: impl Fn(&envs::Observation) -> bool,
    ) -> anyhow::Result<bool> {
        let cam = self.obs.camera.position;
        let Some(p) = targets.iter().min_by(|a, b| {
            let d = |p: &[f64; 3]| (p[0] - cam.x).hypot(p[2] - cam.z);
            d(a).total_cmp(&d(b))
        }) else {
            return Ok(enough(&self.obs));
        };
        let dh = (p[0] - cam.x).hypot(p[2] - cam.z).max(0.05);
        let want = (cam.y - p[1]).atan2(dh).to_degrees();
        let want = ((want / 15.0).round() as i32 * 15).clamp(HORIZON_MIN_DEG, HORIZON_MAX_DEG);
        for _ in 0..8 {
            if enough(&self.obs) {
                return Ok(true);
            }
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
        Ok(enough(&self.obs))
    }
}
