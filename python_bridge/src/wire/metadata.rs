//! The built-in simulator's state in AI2-THOR's metadata and image formats (docs/ai2thor.md §4,
//! §6): one agent's metadata as JSON, and the frames bottom row first.

use std::collections::{HashMap, HashSet};

use envs::geometry::{Aabb, CAMERA_HEIGHT_M, FOV_DEG};
use envs::render::class_color;
use envs::{Observation, Pose, WorldState};
use serde_json::{json, Value};

/// What the last action did, as THOR reports it.
#[derive(Clone, Debug, PartialEq)]
pub struct LastAction {
    pub name: String,
    pub success: bool,
    /// `InvalidAction`, `MissingArguments`, `InvalidArgument`; `None` for a refused action.
    pub error_code: Option<&'static str>,
    pub error_message: String,
    pub action_return: Value,
}

impl Default for LastAction {
    fn default() -> LastAction {
        LastAction {
            name: String::new(),
            success: true,
            error_code: None,
            error_message: String::new(),
            action_return: Value::Null,
        }
    }
}

fn xyz(p: [f64; 3]) -> Value {
    json!({"x": p[0], "y": p[1], "z": p[2]})
}

/// THOR's object `name`: the class and a stable suffix from the id.
pub fn object_name(object_type: &str, id: &str) -> String {
    format!("{object_type}_{:08x}", fnv1a(id))
}

fn fnv1a(text: &str) -> u32 {
    text.bytes().fold(0x811c_9dc5_u32, |h, b| {
        (h ^ u32::from(b)).wrapping_mul(0x0100_0193)
    })
}

/// A stable instance colour per name (never black, which means "nothing").
pub fn instance_color(name: &str) -> [u8; 3] {
    let h = fnv1a(name).to_be_bytes();
    let c = [h[1], h[2], h[3]];
    if c == [0, 0, 0] {
        [1, 1, 1]
    } else {
        c
    }
}

fn bounds(aabb: &Aabb) -> Value {
    let corners: Vec<Value> = aabb
        .corners()
        .iter()
        .map(|p| json!([p.x, p.y, p.z]))
        .collect();
    let c = aabb.center();
    json!({
        "cornerPoints": corners,
        "center": {"x": c.x, "y": c.y, "z": c.z},
        "size": {
            "x": aabb.max.x - aabb.min.x,
            "y": aabb.max.y - aabb.min.y,
            "z": aabb.max.z - aabb.min.z,
        },
    })
}

/// The `objects` list: the fields ALFRED reads (2.1.0 names) and their 5.x counterparts.
pub fn objects(world: &WorldState, boxes: &dyn Fn(&envs::ObjectId) -> Option<Aabb>) -> Value {
    let agent = world.agent;
    let camera = [agent.x_m(), agent.y_m + CAMERA_HEIGHT_M, agent.z_m()];
    let list: Vec<Value> = world
        .objects
        .iter()
        .map(|o| {
            let temperature = if world.heated.contains(&o.id) {
                "Hot"
            } else if world.cooled.contains(&o.id) {
                "Cold"
            } else {
                "RoomTemp"
            };
            let dirtyable =
                envs::classes::class(&o.object_type).is_some_and(|c| c.flags.dirtyable);
            let ids = |v: &[envs::ObjectId]| -> Value {
                Value::Array(v.iter().map(|id| Value::String(id.0.clone())).collect())
            };
            let distance = o
                .position
                .iter()
                .zip(camera)
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
                .sqrt();
            let bbox = boxes(&o.id).map(|b| bounds(&b));
            let corners = bbox.as_ref().map(|b| b["cornerPoints"].clone());
            json!({
                "name": object_name(&o.object_type, o.id.as_str()),
                "objectId": o.id.0,
                "objectType": o.object_type,
                "position": xyz(o.position),
                "rotation": {"x": 0.0, "y": 0.0, "z": 0.0},
                "visible": o.visible,
                "isInteractable": o.visible,
                "receptacle": o.receptacle,
                "receptacleObjectIds": if o.receptacle { ids(&o.receptacle_object_ids) } else { Value::Null },
                "parentReceptacles": if o.parent_receptacles.is_empty() { Value::Null } else { ids(&o.parent_receptacles) },
                "parentReceptacle": o.parent_receptacles.first().map(|p| p.0.clone()),
                "toggleable": o.toggleable,
                "isToggled": o.is_toggled,
                "breakable": false,
                "isBroken": false,
                "canFillWithLiquid": false,
                "isFilledWithLiquid": false,
                "fillLiquid": Value::Null,
                "dirtyable": dirtyable,
                "isDirty": o.is_dirty,
                "canBeUsedUp": false,
                "isUsedUp": false,
                "cookable": false,
                "isCooked": false,
                "temperature": temperature,
                "ObjectTemperature": temperature,
                "canChangeTempToHot": false,
                "canChangeTempToCold": false,
                "isHeatSource": false,
                "isColdSource": false,
                "sliceable": o.sliceable,
                "isSliced": o.is_sliced,
                "openable": o.openable,
                "isOpen": o.is_open,
                "openness": if o.is_open { 1.0 } else { 0.0 },
                "pickupable": o.pickupable,
                "isPickedUp": world.inventory.contains(&o.id),
                "moveable": false,
                "mass": 0.0,
                "salientMaterials": [],
                "distance": distance,
                "isMoving": false,
                "axisAlignedBoundingBox": bbox,
                "objectOrientedBoundingBox": Value::Null,
                "objectBounds": corners.map(|c| json!({"objectBoundsCorners": c})),
            })
        })
        .collect();
    Value::Array(list)
}

/// The colour of every instance index in the frame, unique within it, and the `colors` list
/// (instances by objectId or `Floor`/`Wall`, then class colours by class name, as THOR lists
/// both).
pub fn colors(obs: &Observation) -> (Vec<[u8; 3]>, Value) {
    let mut present = vec![false; obs.instances.len()];
    for &i in &obs.frame.instance {
        if let Some(p) = present.get_mut(i as usize) {
            *p = true;
        }
    }
    let mut used = HashSet::new();
    let mut palette = vec![[0u8; 3]; obs.instances.len()];
    let mut list = Vec::new();
    let mut classes: HashMap<String, [u8; 3]> = HashMap::new();
    for (i, instance) in obs.instances.iter().enumerate() {
        let name = match &instance.object {
            Some(id) => id.0.clone(),
            None if instance.class == "Nothing" => continue,
            None => instance.class.clone(),
        };
        let mut c = instance_color(&name);
        while !used.insert(c) {
            c = [c[0], c[1], c[2].wrapping_add(1).max(1)];
        }
        palette[i] = c;
        if present[i] {
            list.push(json!({"name": name, "color": c}));
            classes
                .entry(instance.class.clone())
                .or_insert_with(|| class_color(&instance.class));
        }
    }
    let mut classes: Vec<_> = classes.into_iter().collect();
    classes.sort();
    list.extend(
        classes
            .into_iter()
            .map(|(name, c)| json!({"name": name, "color": c})),
    );
    (palette, Value::Array(list))
}

/// One agent's metadata.
pub struct AgentMetadata<'a> {
    pub scene_name: &'a str,
    pub pose: Pose,
    pub world: Option<&'a WorldState>,
    pub objects: Value,
    pub colors: Value,
    pub last: &'a LastAction,
    pub width: usize,
    pub height: usize,
}

impl AgentMetadata<'_> {
    pub fn to_json(&self) -> Value {
        let p = self.pose;
        let inventory: Vec<Value> = self
            .world
            .map(|w| {
                w.inventory
                    .iter()
                    .map(|id| json!({"objectId": id.0, "objectType": id.object_type()}))
                    .collect()
            })
            .unwrap_or_default();
        json!({
            "agent": {
                "name": "agent",
                "position": xyz([p.x_m(), p.y_m, p.z_m()]),
                "rotation": {"x": 0.0, "y": f64::from(p.rotation_deg()), "z": 0.0},
                "cameraHorizon": f64::from(p.horizon_deg),
                "isStanding": true,
                "inHighFrictionArea": false,
            },
            "objects": self.objects,
            "inventoryObjects": inventory,
            "heldObjectPose": Value::Null,
            "sceneName": self.scene_name,
            "lastAction": self.last.name,
            "lastActionSuccess": self.last.success,
            "errorMessage": self.last.error_message,
            "errorCode": self.last.error_code,
            "actionReturn": self.last.action_return,
            "screenWidth": self.width,
            "screenHeight": self.height,
            "cameraPosition": xyz([p.x_m(), p.y_m + CAMERA_HEIGHT_M, p.z_m()]),
            "fov": FOV_DEG,
            "colors": self.colors,
            "depthFormat": "Meters",
            "thirdPartyCameras": [],
            "collided": false,
            "collidedObjects": [],
            "isSceneAtRest": true,
            "agentId": 0,
            "currentTime": 0.0,
        })
    }
}

/// Rows reversed: THOR sends images bottom row first.
pub fn bottom_up<T: Copy>(pixels: &[T], width: usize, per_pixel: usize) -> Vec<T> {
    let row = width * per_pixel;
    let mut out = Vec::with_capacity(pixels.len());
    if row > 0 {
        for r in pixels.rchunks(row) {
            out.extend_from_slice(r);
        }
    }
    out
}

/// 2.1.0's `colorBounds`: each instance colour in the frame with its pixel box, in the
/// bottom-left coordinates the client flips back (`[x0, H − y1, x1, H − y0]` for rows y0..=y1
/// from the top).
pub fn color_bounds(obs: &Observation, palette: &[[u8; 3]]) -> Value {
    let f = &obs.frame;
    let mut boxes: Vec<Option<[usize; 4]>> = vec![None; palette.len()];
    for (k, &i) in f.instance.iter().enumerate() {
        let (x, y) = (k % f.width.max(1), k / f.width.max(1));
        if let Some(b) = boxes.get_mut(i as usize) {
            let e = b.get_or_insert([x, y, x, y]);
            e[0] = e[0].min(x);
            e[1] = e[1].min(y);
            e[2] = e[2].max(x);
            e[3] = e[3].max(y);
        }
    }
    let h = f.height;
    let list: Vec<Value> = boxes
        .iter()
        .enumerate()
        .filter(|(i, _)| palette[*i] != [0, 0, 0])
        .filter_map(|(i, b)| {
            b.map(
                |[x0, y0, x1, y1]| json!({"color": palette[i], "bounds": [x0, h - y1, x1, h - y0]}),
            )
        })
        .collect();
    Value::Array(list)
}

/// Which frames to encode besides RGB.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Wanted {
    pub depth: bool,
    pub ids: bool,
    pub classes: bool,
}

/// The frames AI2-THOR sends for an observation, bottom row first: RGB24, depth as f32
/// metres, instance ids as RGBA (alpha 255), classes as RGB24. Frames not wanted are empty.
pub struct Images {
    pub rgb: Vec<u8>,
    pub depth: Vec<u8>,
    pub ids: Vec<u8>,
    pub classes: Vec<u8>,
}

/// Frame encodings: ai2thor 5.x's, or 2.1.0's (the build ALFRED pins).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    /// Depth as f32 metres, ids as RGBA.
    Current,
    /// Depth in 3 bytes (`R + G/256 + B/65536` in units of 10/256 m; R = 255 is "far"),
    /// ids as RGB.
    Legacy,
}

/// 2.1.0's 3-byte depth for `metres` (docs/ai2thor.md §6.1).
pub fn legacy_depth(metres: f32) -> [u8; 3] {
    let v = f64::from(metres) * 25.6;
    if !(0.0..255.0).contains(&v) {
        return [255, 0, 0];
    }
    let r = v.floor();
    let g = ((v - r) * 256.0).floor();
    let b = (((v - r) * 256.0 - g) * 256.0).floor();
    [r as u8, g as u8, b as u8]
}

pub fn images(
    obs: &Observation,
    palette: &[[u8; 3]],
    wanted: Wanted,
    encoding: Encoding,
) -> Images {
    let f = &obs.frame;
    let (w, n) = (f.width, f.width * f.height);
    let legacy = encoding == Encoding::Legacy;
    let rgb = bottom_up(&f.rgb, w, 3);
    let mut depth = Vec::new();
    if wanted.depth {
        depth.reserve(n * 4);
        for row in f.depth_m.rchunks(w.max(1)) {
            for &d in row {
                if legacy {
                    depth.extend_from_slice(&legacy_depth(d));
                } else {
                    depth.extend_from_slice(&d.to_le_bytes());
                }
            }
        }
    }
    let mut ids = Vec::new();
    if wanted.ids {
        ids.reserve(n * 4);
        for row in f.instance.rchunks(w.max(1)) {
            for &i in row {
                let c = palette.get(i as usize).copied().unwrap_or([0, 0, 0]);
                if legacy {
                    ids.extend_from_slice(&c);
                } else {
                    ids.extend_from_slice(&[c[0], c[1], c[2], 255]);
                }
            }
        }
    }
    let mut classes = Vec::new();
    if wanted.classes {
        let colors: Vec<[u8; 3]> = obs
            .instances
            .iter()
            .map(|inst| match inst.class.as_str() {
                "Nothing" => [0, 0, 0],
                class => class_color(class),
            })
            .collect();
        classes.reserve(n * 3);
        for row in f.instance.rchunks(w.max(1)) {
            for &i in row {
                classes.extend_from_slice(&colors.get(i as usize).copied().unwrap_or([0, 0, 0]));
            }
        }
    }
    Images {
        rgb,
        depth,
        ids,
        classes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_are_reversed_pixels_kept() {
        // 2×2 RGB: top row (1,2), bottom row (3,4).
        let px = [1, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4];
        assert_eq!(
            bottom_up(&px, 2, 3),
            vec![3, 3, 3, 4, 4, 4, 1, 1, 1, 2, 2, 2]
        );
    }

    #[test]
    fn legacy_depth_decodes_as_the_2_1_0_client_does() {
        // The client: mm = (R + G/256 + B/65536) · 10/256 · 1000, R = 255 → 10 m, clip 5 m.
        let decode = |[r, g, b]: [u8; 3]| {
            let v = if r == 255 {
                256.0
            } else {
                f64::from(r) + f64::from(g) / 256.0 + f64::from(b) / 65536.0
            };
            (v * 10.0 / 256.0 * 1000.0).min(5000.0)
        };
        for m in [0.0f32, 0.02, 1.0, 2.5, 4.999] {
            let mm = decode(legacy_depth(m));
            assert!((mm - f64::from(m) * 1000.0).abs() < 0.01, "{m} m → {mm} mm");
        }
        assert_eq!(legacy_depth(2.5), [64, 0, 0]);
        assert_eq!(decode(legacy_depth(f32::INFINITY)), 5000.0);
        assert_eq!(decode(legacy_depth(12.0)), 5000.0);
    }

    #[test]
    fn names_and_colours_are_stable() {
        // FNV-1a 32 of "a" is 0xe40c292c (the published test vector).
        assert_eq!(fnv1a("a"), 0xe40c_292c);
        assert_eq!(instance_color("a"), [0x0c, 0x29, 0x2c]);
        assert_eq!(object_name("Apple", "a"), "Apple_e40c292c");
    }
}
