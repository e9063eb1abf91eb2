//! The scene's collision geometry in parry3d, and AI2-THOR's interaction visibility over it:
//! rays from the camera to points on the target, which is visible when one ray enters it
//! before anything else blocks the way (THOR's `CheckIfVisibilityPointRaycast`).
//!
//! Every body is a box (our scenes know objects by box), so the BVH's leaves are the shapes
//! themselves and a leaf test is parry's ray–AABB slab test. The BVH is rebuilt whenever the
//! scene changes: building it over a hundred boxes takes microseconds, less than refitting
//! would save.

use nalgebra::{Point3, Vector3};
use parry3d::bounding_volume::Aabb as Leaf;
use parry3d::math::Real;
use parry3d::partitioning::{Bvh, BvhBuildStrategy};
use parry3d::query::{Ray, RayCast};

use crate::geometry::{Aabb, Camera, REACH_M};
use crate::render::Quad;

/// How a body stops rays.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Collider {
    /// A closed box: blocks where the ray enters it.
    Solid,
    /// An open container seen into: only its far side (back and walls) blocks, where the ray
    /// leaves the box, so what lies inside stays visible.
    Shell,
}

/// One body of the scene: a wall (`owner` is `None`) or an object's collider.
#[derive(Clone, Debug, PartialEq)]
pub struct Body {
    pub aabb: Aabb,
    pub collider: Collider,
    pub owner: Option<usize>,
}

/// Walls are quads; as boxes they get this thickness so the slab test never divides a flat axis.
const WALL_THICKNESS_M: f64 = 0.02;

/// A ray stops this far short of the target's surface, so a body that merely touches the
/// target (a counter under a mug) does not count as in front of it.
const CONTACT_M: Real = 0.01;

/// The collision geometry of one scene state.
#[derive(Clone, Debug)]
pub struct Geometry {
    bodies: Vec<Body>,
    leaves: Vec<Leaf>,
    bvh: Bvh,
}

impl Geometry {
    pub fn new(bodies: Vec<Body>) -> Geometry {
        let leaves: Vec<Leaf> = bodies.iter().map(|b| leaf(&b.aabb)).collect();
        let bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, &leaves);
        Geometry {
            bodies,
            leaves,
            bvh,
        }
    }

    /// The walls among the room's quads (the floor is left out: no ray to a target passes
    /// under it), as thin boxes.
    pub fn walls(quads: &[Quad], wall_instance: u32) -> impl Iterator<Item = Body> + '_ {
        quads
            .iter()
            .filter(move |q| q.instance == wall_instance)
            .map(|q| {
                let mut min = q.corners[0];
                let mut max = q.corners[0];
                for c in &q.corners[1..] {
                    min = min.inf(c);
                    max = max.sup(c);
                }
                let half = Vector3::repeat(WALL_THICKNESS_M / 2.0);
                Body {
                    aabb: Aabb {
                        min: min - half,
                        max: max + half,
                    },
                    collider: Collider::Solid,
                    owner: None,
                }
            })
    }

    /// Whether the segment from `from` to the point where it first enters `target` is clear of
    /// every body that `blocks` (by owner; walls always block).
    fn reaches(
        &self,
        from: &Point3<f64>,
        to: &Point3<f64>,
        target: &Leaf,
        blocks: &impl Fn(usize) -> bool,
    ) -> bool {
        let offset = to - from;
        let length = offset.norm();
        if length < 1e-9 {
            return true;
        }
        let dir = offset / length;
        let ray = Ray::new(point(from), vector(&dir));
        // The point lies in the target, so the ray enters it no later than `length`.
        let enter = target
            .cast_local_ray(&ray, length as Real, true)
            .unwrap_or(length as Real);
        let limit = enter - CONTACT_M;
        if limit <= 0.0 {
            return true;
        }
        let hit = self.bvh.cast_ray(&ray, limit, |leaf, best| {
            let body = self.bodies.get(leaf as usize)?;
            if body.owner.is_some_and(|o| !blocks(o)) {
                return None;
            }
            let (t_in, t_out) = self.leaves[leaf as usize].clip_ray_parameters(&ray)?;
            let t = match body.collider {
                Collider::Solid => t_in,
                Collider::Shell => t_out,
            };
            (t < best).then_some(t)
        });
        hit.is_none()
    }

    /// THOR's rule: `target` is visible when a ray from the camera reaches one of its sample
    /// points (a 3×3×3 grid over the box, pulled slightly inside) that lies in the image and
    /// within [`REACH_M`] (horizontally), with no blocking body in front of it.
    pub fn visible(&self, camera: &Camera, target: &Aabb, blocks: impl Fn(usize) -> bool) -> bool {
        let target_leaf = leaf(target);
        let inset = |lo: f64, hi: f64, t: f64| {
            let margin = ((hi - lo) * 0.05).min(0.01);
            lo + margin + t * (hi - lo - 2.0 * margin)
        };
        let t = [0.0, 0.5, 1.0];
        for &fx in &t {
            for &fy in &t {
                for &fz in &t {
                    let p = Point3::new(
                        inset(target.min.x, target.max.x, fx),
                        inset(target.min.y, target.max.y, fy),
                        inset(target.min.z, target.max.z, fz),
                    );
                    if (p.x - camera.position.x).hypot(p.z - camera.position.z) > REACH_M
                        || !in_image(camera, &p)
                    {
                        continue;
                    }
                    if self.reaches(&camera.position, &p, &target_leaf, &blocks) {
                        return true;
                    }
                }
            }
        }
        false
    }
}

/// Whether `p` projects inside the camera's square image.
fn in_image(camera: &Camera, p: &Point3<f64>) -> bool {
    let c = camera.camera_from_world(p);
    let t = camera.tan_half_fov * c.z;
    c.z > 1e-9 && c.x.abs() <= t && c.y.abs() <= t
}

fn point(p: &Point3<f64>) -> parry3d::math::Point<Real> {
    parry3d::math::Point::new(p.x as Real, p.y as Real, p.z as Real)
}

fn vector(v: &Vector3<f64>) -> parry3d::math::Vector<Real> {
    parry3d::math::Vector::new(v.x as Real, v.y as Real, v.z as Real)
}

fn leaf(b: &Aabb) -> Leaf {
    Leaf::new(point(&b.min), point(&b.max))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose;

    fn body(center: [f64; 3], half: [f64; 3], collider: Collider, owner: usize) -> Body {
        Body {
            aabb: Aabb::from_center(center, half),
            collider,
            owner: Some(owner),
        }
    }

    /// The agent at the origin facing +z; its camera is at (0, 1.575, 0).
    fn camera(horizon_deg: i32) -> Camera {
        Pose {
            cell: (0, 0),
            y_m: 0.9,
            heading: 0,
            horizon_deg,
        }
        .camera()
    }

    /// A mug (owner 0) 1 m ahead at counter height.
    fn mug() -> Aabb {
        Aabb::from_center([0.0, 1.0, 1.0], [0.05; 3])
    }

    #[test]
    fn an_open_line_of_sight_sees_the_target() {
        let g = Geometry::new(vec![]);
        assert!(g.visible(&camera(30), &mug(), |_| true));
    }

    #[test]
    fn a_closed_cabinet_hides_what_is_in_it_and_an_open_one_shows_it() {
        // A cabinet box 0.3 m deep around the mug: closed, every ray enters the cabinet first
        // (its front face at z = 0.85, the mug's at 0.95); open, the rays leave it only at its
        // back (z = 1.15), behind the mug.
        let cabinet = |collider| body([0.0, 1.0, 1.0], [0.3, 0.3, 0.15], collider, 1);
        let closed = Geometry::new(vec![cabinet(Collider::Solid)]);
        assert!(!closed.visible(&camera(30), &mug(), |_| true));
        let open = Geometry::new(vec![cabinet(Collider::Shell)]);
        assert!(open.visible(&camera(30), &mug(), |_| true));
        // The same door between the camera and a mug behind the cabinet hides it either way:
        // an open cabinet's back still stands in front.
        let behind = Aabb::from_center([0.0, 1.0, 1.4], [0.05; 3]);
        assert!(!closed.visible(&camera(30), &behind, |_| true));
        assert!(!open.visible(&camera(30), &behind, |_| true));
        // Exempting the cabinet (the caller's rule for the target's own receptacle) shows it.
        assert!(closed.visible(&camera(30), &mug(), |o| o != 1));
    }

    #[test]
    fn beyond_reach_or_out_of_the_image_is_not_visible() {
        let g = Geometry::new(vec![]);
        // 1.6 m ahead: every sample point is more than 1.5 m away horizontally.
        let far = Aabb::from_center([0.0, 1.0, 1.66], [0.05; 3]);
        assert!(!g.visible(&camera(30), &far, |_| true));
        // 1.4 m ahead it is in reach.
        let near = Aabb::from_center([0.0, 1.0, 1.4], [0.05; 3]);
        assert!(g.visible(&camera(30), &near, |_| true));
        // Behind the camera.
        let behind = Aabb::from_center([0.0, 1.0, -1.0], [0.05; 3]);
        assert!(!g.visible(&camera(30), &behind, |_| true));
    }

    #[test]
    fn an_object_under_a_table_is_seen_between_its_top_and_the_floor() {
        // A table top 1.2 m × 1.2 m at 0.70–0.75 m, its near edge 0.4 m ahead, and a box on the
        // floor under it, 0.6 m ahead (top at 0.2 m). At horizon 60 the camera (1.575 m) looks
        // down at 60° ± 30°: the ray to the box's near top corner falls 1.375 m over 0.55 m, a
        // 68° dip, so it passes under the top's near edge (at 0.4 m the ray is at 0.575 m, below
        // 0.70) and reaches the box.
        let top = body([0.0, 0.725, 1.0], [0.6, 0.025, 0.6], Collider::Solid, 1);
        let under = Aabb::from_center([0.0, 0.1, 0.65], [0.1, 0.1, 0.1]);
        let table = Geometry::new(vec![top.clone()]);
        assert!(table.visible(&camera(60), &under, |_| true));
        // At horizon 30 the box is out of the image (it is 60° below the axis's 30°).
        assert!(!table.visible(&camera(30), &under, |_| true));
        // Deeper under the table (1.2 m ahead) every ray crosses the top first.
        let deep = Aabb::from_center([0.0, 0.1, 1.2], [0.1, 0.1, 0.1]);
        assert!(!table.visible(&camera(60), &deep, |_| true));
        // A table modelled as a solid box down to the floor would hide even the near one.
        let block = body([0.0, 0.375, 1.0], [0.6, 0.375, 0.6], Collider::Solid, 1);
        assert!(!Geometry::new(vec![block]).visible(&camera(60), &under, |_| true));
    }

    #[test]
    fn a_touching_support_does_not_hide_what_stands_on_it() {
        // A counter whose top is the mug's bottom face (y = 0.95).
        let counter = body([0.0, 0.5, 1.0], [0.5, 0.45, 0.5], Collider::Solid, 1);
        let g = Geometry::new(vec![counter]);
        assert!(g.visible(&camera(30), &mug(), |_| true));
    }

    #[test]
    fn walls_block() {
        let wall = Quad {
            corners: [
                Point3::new(-1.0, 0.0, 0.5),
                Point3::new(1.0, 0.0, 0.5),
                Point3::new(1.0, 2.7, 0.5),
                Point3::new(-1.0, 2.7, 0.5),
            ],
            instance: 2,
            color: [0; 3],
        };
        let floor = Quad {
            instance: 1,
            ..wall.clone()
        };
        let walls: Vec<Body> = Geometry::walls(&[wall, floor], 2).collect();
        assert_eq!(walls.len(), 1);
        assert!((walls[0].aabb.max.z - walls[0].aabb.min.z - WALL_THICKNESS_M).abs() < 1e-12);
        let g = Geometry::new(walls);
        // Walls block whatever the caller exempts.
        assert!(!g.visible(&camera(30), &mug(), |_| false));
    }
}
