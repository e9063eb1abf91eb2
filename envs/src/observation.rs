//! What the agent sees: one egocentric frame with depth and instance masks, and the camera.

use serde::{Deserialize, Serialize};

use crate::geometry::{Camera, Pose};
use crate::object::ObjectId;
use crate::render::Frame;

/// What one instance index of [`Frame::instance`] shows.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Instance {
    /// `None` for the floor, walls and empty pixels.
    pub object: Option<ObjectId>,
    /// THOR class name, `Floor`, `Wall` or `Nothing`.
    pub class: String,
}

/// One observation: the frame, the camera that took it, and the instance table.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    pub pose: Pose,
    pub camera: Camera,
    pub frame: Frame,
    /// Indexed by the values of `frame.instance`.
    pub instances: Vec<Instance>,
}

impl Observation {
    /// The object classes with at least one pixel in the frame (not floor, walls or empty).
    pub fn visible_classes(&self) -> std::collections::BTreeSet<String> {
        let mut shown = vec![false; self.instances.len()];
        for &i in &self.frame.instance {
            if let Some(s) = shown.get_mut(i as usize) {
                *s = true;
            }
        }
        self.instances
            .iter()
            .zip(shown)
            .filter(|(inst, s)| *s && inst.object.is_some())
            .map(|(inst, _)| inst.class.clone())
            .collect()
    }

    /// Pinhole intrinsics (fx = fy, cx, cy) in pixels for the frame size.
    pub fn intrinsics(&self) -> (f64, f64, f64) {
        let w = self.frame.width as f64;
        let h = self.frame.height as f64;
        (w / 2.0 / self.camera.tan_half_fov, w / 2.0, h / 2.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Only the instances some pixel shows count, and the floor and walls (no object) never.
    #[test]
    fn visible_classes_are_the_objects_some_pixel_shows() {
        let inst = |class: &str, object: bool| Instance {
            object: object.then(|| ObjectId(format!("{class}|0|0|0"))),
            class: class.into(),
        };
        let obs = Observation {
            pose: Pose {
                cell: (0, 0),
                y_m: 0.9,
                heading: 0,
                horizon_deg: 0,
            },
            camera: Camera::new(nalgebra::Point3::new(0.0, 1.5, 0.0), 0.0, 0.0),
            frame: Frame {
                width: 3,
                height: 1,
                rgb: vec![0; 9],
                depth_m: vec![1.0; 3],
                // Floor, apple, apple; the mug (2) is in the table but on no pixel, and a
                // value past the table (9) names nothing.
                instance: vec![0, 1, 9],
            },
            instances: vec![inst("Floor", false), inst("Apple", true), inst("Mug", true)],
        };
        let seen: Vec<String> = obs.visible_classes().into_iter().collect();
        assert_eq!(seen, vec!["Apple".to_string()]);
    }
}
