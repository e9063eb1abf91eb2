//! The built-in simulator behind AI2-THOR's action API: one session of the stand-in process.
//! It turns each action the Python client sends into simulator calls and answers with THOR's
//! metadata and frames.
//!
//! Scene set-up follows ALFRED's restore (`Reset`, `Initialize`, `SetObjectToggles`,
//! `SetStateOfAllObjects`, `SetObjectPoses`, `TeleportFull`): toggles and dirt are recorded and
//! take effect at `SetObjectPoses`, which rebuilds the scene. When the poses are those of a
//! recorded ALFRED trajectory, the rebuild also uses that recording's plan as evidence of what
//! THOR knows and ALFRED's data does not store (which receptacle holds what, which doors stand
//! open): the same scene the direct simulator builds for that episode.

use std::collections::HashMap;
use std::sync::Arc;

use envs::alfred::trajectory::{InitAction, ObjectPose, ObjectToggle, Scene};
use envs::alfred::{Constants, Layouts, Trajectory};
use envs::render::FRAME_PX;
use envs::{Action, ActionFailure, Env, ObjectId, Pose, Simulator};
use serde_json::{json, Value};

use crate::error::Result;
use crate::wire::metadata::{self, AgentMetadata, LastAction, Wanted};
use crate::wire::Field;

/// ALFRED's Initialize values the simulator is built for.
const GRID_SIZE: f64 = 0.25;
const VISIBILITY_M: f64 = 1.5;

/// Why an action produced no effect: a refusal (data, `lastActionSuccess = false`) or an
/// unusable request (THOR's error codes, which the client raises as `ValueError`).
enum Refusal {
    Failed(String),
    Invalid(&'static str, String),
}

fn invalid(message: impl Into<String>) -> Refusal {
    Refusal::Invalid("InvalidArgument", message.into())
}

type Outcome = std::result::Result<Value, Refusal>;

/// Which client the stand-in answers: the metadata and frame encodings differ.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Protocol {
    /// ai2thor 5.x over named pipes: msgpack metadata, f32 depth in metres, RGBA ids.
    #[default]
    Fifo5,
    /// ai2thor 2.1.0 over HTTP: JSON metadata, 3-byte depth, RGB ids and `colorBounds`.
    Http2,
    /// ai2thor 5.x with `server_class=WsgiServer`: HTTP with JSON metadata, 5.x's frames.
    Wsgi5,
}

/// One stand-in session.
pub struct StandIn {
    protocol: Protocol,
    sim: Simulator,
    layouts: Arc<Layouts>,
    /// Recorded trajectories by floor plan, to recognise ALFRED's scene restores.
    recordings: HashMap<String, Vec<Arc<Trajectory>>>,
    scene_name: String,
    floor_plan: Option<String>,
    toggles: Vec<ObjectToggle>,
    dirty: bool,
    /// Which frames to send besides RGB (set by `Initialize`).
    flags: Wanted,
    last: LastAction,
    sequence_id: i64,
    /// The recorded trajectory the current scene was rebuilt from, if any.
    matched: Option<String>,
}

impl StandIn {
    pub fn new(
        layouts: Arc<Layouts>,
        constants: Arc<Constants>,
        recordings: impl IntoIterator<Item = Arc<Trajectory>>,
    ) -> StandIn {
        let mut by_plan: HashMap<String, Vec<Arc<Trajectory>>> = HashMap::new();
        for t in recordings {
            by_plan
                .entry(t.scene.floor_plan.clone())
                .or_default()
                .push(t);
        }
        StandIn {
            protocol: Protocol::default(),
            sim: Simulator::new(Arc::clone(&layouts), constants),
            layouts,
            recordings: by_plan,
            scene_name: String::new(),
            floor_plan: None,
            toggles: Vec::new(),
            dirty: false,
            flags: Wanted::default(),
            last: LastAction::default(),
            sequence_id: 0,
            matched: None,
        }
    }

    /// Answer in another protocol's encodings.
    pub fn with_protocol(mut self, protocol: Protocol) -> StandIn {
        self.protocol = protocol;
        self
    }

    /// The task of the recording the current scene was rebuilt from.
    pub fn matched_recording(&self) -> Option<&str> {
        self.matched.as_deref()
    }

    /// The unsolicited first message (sequence id 0).
    pub fn hello(&mut self) -> Result<Vec<(Field, Vec<u8>)>> {
        self.encode()
    }

    /// Answer one action (a JSON document from the client).
    pub fn handle_json(&mut self, body: &[u8]) -> Result<Vec<(Field, Vec<u8>)>> {
        match serde_json::from_slice::<Value>(body) {
            Ok(action) => self.handle(&action),
            Err(e) => {
                // Without a readable sequence id, answer the one the client expects next.
                self.sequence_id = self.sequence_id.wrapping_add(1);
                self.last = LastAction {
                    name: String::new(),
                    success: false,
                    error_code: Some("InvalidArgument"),
                    error_message: format!("the action is not valid JSON: {e}"),
                    action_return: Value::Null,
                };
                self.encode()
            }
        }
    }

    pub fn handle(&mut self, action: &Value) -> Result<Vec<(Field, Vec<u8>)>> {
        self.sequence_id = action
            .get("sequenceId")
            .and_then(Value::as_i64)
            .unwrap_or(self.sequence_id.wrapping_add(1));
        let name = action
            .get("action")
            .and_then(Value::as_str)
            .unwrap_or("")
            .to_string();
        let outcome = if name.is_empty() {
            Err(Refusal::Invalid(
                "MissingArguments",
                "the message has no \"action\" name".into(),
            ))
        } else {
            self.apply(&name, action)?
        };
        self.last = match outcome {
            Ok(action_return) => LastAction {
                name,
                success: true,
                error_code: None,
                error_message: String::new(),
                action_return,
            },
            Err(Refusal::Failed(message)) => LastAction {
                name,
                success: false,
                error_code: None,
                error_message: message,
                action_return: Value::Null,
            },
            Err(Refusal::Invalid(code, message)) => LastAction {
                name,
                success: false,
                error_code: Some(code),
                error_message: message,
                action_return: Value::Null,
            },
        };
        self.encode()
    }

    /// `Err` only for a broken simulator; refusals are `Ok(Err(_))`.
    fn apply(&mut self, name: &str, a: &Value) -> Result<Outcome> {
        Ok(match name {
            "Reset" => self.reset(a),
            "Initialize" => self.initialize(a),
            "GetScenesInBuild" => Ok(self.scenes_in_build()),
            "ChangeResolution" => change_resolution(a),
            "ChangeQuality" | "Pass" | "Done" => Ok(Value::Null),
            "SetObjectToggles" => self.set_toggles(a),
            "SetStateOfAllObjects" => self.set_state_of_all_objects(a),
            "SetObjectPoses" => self.set_poses(a)?,
            _ if self.floor_plan.is_none() => Err(Refusal::Invalid(
                "InvalidAction",
                format!("{name}: no scene is loaded; send Reset first"),
            )),
            "GetReachablePositions" => Ok(self.reachable_positions()),
            "TeleportFull" | "Teleport" => self.teleport(a)?,
            "MoveAhead" => self.move_ahead(a)?,
            "RotateLeft" | "RotateRight" => self.rotate(name, a)?,
            "LookUp" | "LookDown" => self.look(name, a)?,
            "PickupObject" => self.object_action(a, Action::Pickup)?,
            "OpenObject" => self.object_action(a, Action::Open)?,
            "CloseObject" => self.object_action(a, Action::Close)?,
            "ToggleObjectOn" => self.object_action(a, Action::ToggleOn)?,
            "ToggleObjectOff" => self.object_action(a, Action::ToggleOff)?,
            "SliceObject" => self.object_action(a, Action::Slice)?,
            "PutObject" => self.put_object(a)?,
            "CleanObject" => match object_id(a) {
                Ok(id) => failure_or_null(self.sim.clean(&id)?),
                Err(r) => Err(r),
            },
            _ => Err(Refusal::Invalid(
                "InvalidAction",
                format!("the built-in simulator does not implement {name}"),
            )),
        })
    }

    /// The scenes the stand-in can load, under THOR's `_physics` names, sorted.
    fn scenes_in_build(&self) -> Value {
        let mut names: Vec<String> = self
            .layouts
            .0
            .keys()
            .map(|k| format!("{k}_physics"))
            .collect();
        names.sort();
        json!(names)
    }

    /// `SetStateOfAllObjects`: dirt takes effect at the next `SetObjectPoses`.
    fn set_state_of_all_objects(&mut self, a: &Value) -> Outcome {
        match a.get("StateChange").and_then(Value::as_str) {
            Some("CanBeDirty") => {
                self.dirty = true;
                Ok(Value::Null)
            }
            // The simulator has no liquids: every fillable is empty already.
            Some("CanBeFilled") => Ok(Value::Null),
            other => Err(invalid(format!(
                "SetStateOfAllObjects: unsupported StateChange {other:?} \
                 (CanBeDirty and CanBeFilled are supported)"
            ))),
        }
    }

    /// The navigable cells as THOR's positions, at the agent's height.
    fn reachable_positions(&self) -> Value {
        let y = self.sim.agent_pose().map_or(0.0, |p| p.y_m);
        let cells: Vec<Value> = self
            .sim
            .navigable_cells()
            .into_iter()
            .map(|(x, z)| {
                json!({"x": f64::from(x) * GRID_SIZE, "y": y, "z": f64::from(z) * GRID_SIZE})
            })
            .collect();
        Value::Array(cells)
    }

    /// `MoveAhead`, of the grid step only.
    fn move_ahead(&mut self, a: &Value) -> Result<Outcome> {
        if let Some(m) = number(a, "moveMagnitude") {
            if (m - GRID_SIZE).abs() > 1e-6 {
                return Ok(Err(invalid(format!(
                    "MoveAhead: moveMagnitude {m} (the simulator moves {GRID_SIZE} m)"
                ))));
            }
        }
        self.step(&Action::MoveAhead)
    }

    /// `RotateLeft` or `RotateRight` (`name`), by 90° only.
    fn rotate(&mut self, name: &str, a: &Value) -> Result<Outcome> {
        let degrees = number(a, "degrees").unwrap_or(90.0);
        if (degrees - 90.0).abs() > 1e-6 {
            return Ok(Err(invalid(format!(
                "{name}: degrees {degrees} (the simulator turns 90°)"
            ))));
        }
        let action = if name == "RotateLeft" {
            Action::RotateLeft
        } else {
            Action::RotateRight
        };
        self.step(&action)
    }

    /// `LookUp` or `LookDown` (`name`) by whole 15° steps, as a teleport to the new horizon.
    fn look(&mut self, name: &str, a: &Value) -> Result<Outcome> {
        // 5.x defaults to 30°; ALFRED's 15° steps are TeleportFull in 2.1.0.
        let degrees = number(a, "degrees").unwrap_or(30.0);
        let steps = degrees / 15.0;
        // Beyond ±90° of horizon no look is valid; a huge count must not overflow.
        if steps.fract().abs() > 1e-6 || !(0.0..=12.0).contains(&steps) {
            return Ok(Err(invalid(format!(
                "{name}: degrees {degrees} (multiples of 15° from 0 to 180 only)"
            ))));
        }
        let Some(mut pose) = self.sim.agent_pose() else {
            return Ok(Err(invalid("no agent")));
        };
        let sign = if name == "LookUp" { -1 } else { 1 };
        pose.horizon_deg += sign * 15 * steps as i32;
        Ok(failure_or_null(self.sim.teleport(pose)?))
    }

    /// `PutObject` in either version's arguments.
    fn put_object(&mut self, a: &Value) -> Result<Outcome> {
        // 2.1.0 (ALFRED): objectId = the held object, receptacleObjectId = where;
        // 5.x: objectId = where.
        let target = a
            .get("receptacleObjectId")
            .or_else(|| a.get("objectId"))
            .and_then(Value::as_str);
        match target {
            Some(id) => self.step(&Action::Put(ObjectId(id.to_string()))),
            None => Ok(Err(Refusal::Invalid(
                "MissingArguments",
                "PutObject needs receptacleObjectId (2.1.0) or objectId (5.x)".into(),
            ))),
        }
    }

    fn step(&mut self, action: &Action) -> Result<Outcome> {
        let outcome = self.sim.step(action)?;
        Ok(failure_or_null(outcome.failure))
    }

    fn object_action(&mut self, a: &Value, make: fn(ObjectId) -> Action) -> Result<Outcome> {
        match object_id(a) {
            Ok(id) => self.step(&make(id)),
            Err(r) => Ok(Err(r)),
        }
    }

    fn reset(&mut self, a: &Value) -> Outcome {
        let Some(scene) = a.get("sceneName").and_then(Value::as_str) else {
            return Err(Refusal::Invalid(
                "MissingArguments",
                "Reset needs sceneName".into(),
            ));
        };
        let floor_plan = scene.strip_suffix("_physics").unwrap_or(scene).to_string();
        let Some(layout) = self.layouts.get(&floor_plan) else {
            return Err(invalid(format!(
                "Reset: no floor plan {scene:?} in the built-in simulator's layouts"
            )));
        };
        // A bare reset: the floor plan's furniture, no small objects (ALFRED places those
        // with SetObjectPoses), the agent on the first reachable point.
        let [x, z] = layout.reachable.first().copied().unwrap_or([0.0, 0.0]);
        let trajectory = Trajectory::from_scene(
            scene,
            Scene {
                dirty_and_empty: false,
                floor_plan: floor_plan.clone(),
                scene_num: floor_plan
                    .trim_start_matches("FloorPlan")
                    .parse()
                    .unwrap_or(0),
                init_action: InitAction {
                    x,
                    y: 0.9,
                    z,
                    rotation: 0.0,
                    horizon: 0.0,
                },
                object_poses: Vec::new(),
                object_toggles: Vec::new(),
            },
        );
        if let Err(e) = self.sim.reset_trajectory(&trajectory) {
            return Err(invalid(format!("Reset {scene}: {e}")));
        }
        self.scene_name = scene.to_string();
        self.floor_plan = Some(floor_plan);
        self.toggles.clear();
        self.dirty = false;
        self.matched = None;
        Ok(Value::Null)
    }

    fn initialize(&mut self, a: &Value) -> Outcome {
        if let Some(g) = number(a, "gridSize") {
            if (g - GRID_SIZE).abs() > 1e-9 {
                return Err(invalid(format!(
                    "Initialize: gridSize {g} (the built-in simulator uses {GRID_SIZE})"
                )));
            }
        }
        if let Some(fov) = number(a, "fieldOfView") {
            if (fov - envs::geometry::FOV_DEG).abs() > 1e-9 {
                return Err(invalid(format!(
                    "Initialize: fieldOfView {fov} (the built-in simulator renders 60°)"
                )));
            }
        }
        if let Some(v) = number(a, "visibilityDistance") {
            if (v - VISIBILITY_M).abs() > 1e-9 {
                return Err(invalid(format!(
                    "Initialize: visibilityDistance {v} (the built-in simulator uses {VISIBILITY_M} m)"
                )));
            }
        }
        let flag = |names: &[&str]| {
            names
                .iter()
                .any(|n| a.get(*n).and_then(Value::as_bool).unwrap_or(false))
        };
        self.flags = Wanted {
            depth: flag(&["renderDepthImage"]),
            ids: flag(&["renderInstanceSegmentation", "renderObjectImage"]),
            classes: flag(&["renderSemanticSegmentation", "renderClassImage"]),
        };
        Ok(json!({"cameraNearPlane": 0.1, "cameraFarPlane": 20.0}))
    }

    fn set_toggles(&mut self, a: &Value) -> Outcome {
        let Some(list) = a.get("objectToggles") else {
            return Err(Refusal::Invalid(
                "MissingArguments",
                "SetObjectToggles needs objectToggles".into(),
            ));
        };
        let toggles: Vec<ObjectToggle> = serde_json::from_value(list.clone())
            .map_err(|e| invalid(format!("SetObjectToggles: objectToggles: {e}")))?;
        self.toggles = toggles;
        Ok(Value::Null)
    }

    fn set_poses(&mut self, a: &Value) -> Result<Outcome> {
        let Some(floor_plan) = self.floor_plan.clone() else {
            return Ok(Err(Refusal::Invalid(
                "InvalidAction",
                "SetObjectPoses: no scene is loaded; send Reset first".into(),
            )));
        };
        let Some(list) = a.get("objectPoses") else {
            return Ok(Err(Refusal::Invalid(
                "MissingArguments",
                "SetObjectPoses needs objectPoses".into(),
            )));
        };
        let poses: Vec<ObjectPose> = match serde_json::from_value(list.clone()) {
            Ok(p) => p,
            Err(e) => return Ok(Err(invalid(format!("SetObjectPoses: objectPoses: {e}")))),
        };
        let start = self.sim.agent_pose().unwrap_or_default();
        let recorded = self.recordings.get(&floor_plan).and_then(|list| {
            list.iter().find(|t| {
                same_poses(&t.scene.object_poses, &poses)
                    && t.scene.object_toggles == self.toggles
                    && t.scene.dirty_and_empty == self.dirty
            })
        });
        let trajectory = match recorded {
            Some(t) => (**t).clone(),
            None => Trajectory::from_scene(
                &self.scene_name,
                Scene {
                    dirty_and_empty: self.dirty,
                    floor_plan: floor_plan.clone(),
                    scene_num: 0,
                    init_action: InitAction {
                        x: start.x_m(),
                        y: start.y_m,
                        z: start.z_m(),
                        rotation: f64::from(start.rotation_deg()),
                        horizon: f64::from(start.horizon_deg),
                    },
                    object_poses: poses,
                    object_toggles: self.toggles.clone(),
                },
            ),
        };
        if let Err(e) = self.sim.reset_trajectory(&trajectory) {
            return Ok(Err(invalid(format!("SetObjectPoses: {e}"))));
        }
        self.matched = recorded.map(|t| t.task.clone());
        // Keep the agent where it stood (THOR moves objects, not the agent).
        if self.matched.is_none() {
            let _ = self.sim.teleport(start)?;
        }
        Ok(Ok(Value::Null))
    }

    fn teleport(&mut self, a: &Value) -> Result<Outcome> {
        let Some(current) = self.sim.agent_pose() else {
            return Ok(Err(invalid("no agent")));
        };
        let position = a.get("position");
        let coordinate = |k: &str| number(a, k).or_else(|| position.and_then(|p| number(p, k)));
        let rotation = match a.get("rotation") {
            Some(Value::Object(r)) => r.get("y").and_then(Value::as_f64),
            Some(v) => v.as_f64(),
            None => None,
        }
        .unwrap_or(f64::from(current.rotation_deg()));
        let horizon = number(a, "horizon").unwrap_or(f64::from(current.horizon_deg));
        let (Some(x), Some(z)) = (coordinate("x"), coordinate("z")) else {
            return Ok(Err(Refusal::Invalid(
                "MissingArguments",
                "TeleportFull needs x and z (or position)".into(),
            )));
        };
        let off_grid = |v: f64| ((v / GRID_SIZE).round() * GRID_SIZE - v).abs() > 1e-3;
        if off_grid(x) || off_grid(z) {
            return Ok(Err(invalid(format!(
                "TeleportFull: ({x}, {z}) is off the {GRID_SIZE} m grid"
            ))));
        }
        if ((rotation / 90.0).round() * 90.0 - rotation).abs() > 1e-3 {
            return Ok(Err(invalid(format!(
                "TeleportFull: rotation {rotation}° (quarter turns only)"
            ))));
        }
        let y = coordinate("y").unwrap_or(current.y_m);
        let pose = Pose::from_thor(x, y, z, rotation, horizon);
        Ok(failure_or_null(self.sim.teleport(pose)?))
    }

    /// The reply to the last action: metadata (msgpack for 5.x, JSON for 2.1.0) and the
    /// frames asked for, in the protocol's encodings.
    fn encode(&self) -> Result<Vec<(Field, Vec<u8>)>> {
        let (pose, world, obs) = match self.floor_plan {
            Some(_) => (
                self.sim.agent_pose().unwrap_or_default(),
                Some(self.sim.world_state()?),
                Some(self.sim.observe()?),
            ),
            None => (Pose::default(), None, None),
        };
        let (palette, colors) = match &obs {
            Some(o) => metadata::colors(o),
            None => (Vec::new(), Value::Array(Vec::new())),
        };
        let objects = match &world {
            Some(w) => metadata::objects(w, &|id| self.sim.object_box(id)),
            None => Value::Array(Vec::new()),
        };
        let mut agent = AgentMetadata {
            scene_name: &self.scene_name,
            pose,
            world: world.as_ref(),
            objects,
            colors,
            last: &self.last,
            width: FRAME_PX,
            height: FRAME_PX,
        }
        .to_json();
        let legacy = self.protocol == Protocol::Http2;
        if legacy {
            // 2.1.0 takes instance boxes from here; its depth is the 3-byte legacy encoding.
            agent["colorBounds"] = match &obs {
                Some(o) => metadata::color_bounds(o, &palette),
                None => Value::Array(Vec::new()),
            };
            if let Some(m) = agent.as_object_mut() {
                m.remove("depthFormat");
            }
        }
        let message = json!({
            "agents": [agent],
            "thirdPartyCameras": [],
            "activeAgentId": 0,
            "sequenceId": self.sequence_id,
        });
        let meta = if self.protocol != Protocol::Fifo5 {
            serde_json::to_vec(&message).map_err(|e| crate::BridgeError::Wire(e.to_string()))?
        } else {
            rmp_serde::to_vec_named(&message)?
        };
        let mut fields = vec![(Field::Metadata, meta)];
        let encoding = if legacy {
            metadata::Encoding::Legacy
        } else {
            metadata::Encoding::Current
        };
        let images = match &obs {
            Some(o) => metadata::images(o, &palette, self.flags, encoding),
            None => {
                let n = FRAME_PX * FRAME_PX;
                let per_px = if legacy { 3 } else { 4 };
                metadata::Images {
                    rgb: vec![0; n * 3],
                    depth: vec![0; n * per_px],
                    ids: vec![0; n * per_px],
                    classes: vec![0; n * 3],
                }
            }
        };
        fields.push((Field::Rgb, images.rgb));
        if self.flags.depth {
            fields.push((Field::Depth, images.depth));
        }
        if self.flags.ids {
            fields.push((Field::Ids, images.ids));
        }
        if self.flags.classes {
            fields.push((Field::Classes, images.classes));
        }
        Ok(fields)
    }
}

/// Poses equal up to float noise (values pass through Python's and serde's float printing).
fn same_poses(a: &[ObjectPose], b: &[ObjectPose]) -> bool {
    let close = |p: &envs::alfred::trajectory::Xyz, q: &envs::alfred::trajectory::Xyz| {
        (p.x - q.x).abs() <= 1e-6 && (p.y - q.y).abs() <= 1e-6 && (p.z - q.z).abs() <= 1e-6
    };
    a.len() == b.len()
        && a.iter().zip(b).all(|(p, q)| {
            p.object_name == q.object_name
                && close(&p.position, &q.position)
                && close(&p.rotation, &q.rotation)
        })
}

/// `ChangeResolution`: the simulator renders one frame size only.
fn change_resolution(a: &Value) -> Outcome {
    let (x, y) = (number(a, "x"), number(a, "y"));
    if x == Some(FRAME_PX as f64) && y == Some(FRAME_PX as f64) {
        Ok(Value::Null)
    } else {
        Err(invalid(format!(
            "the built-in simulator renders {FRAME_PX}×{FRAME_PX} frames only \
             (asked for {}×{})",
            show(x),
            show(y)
        )))
    }
}

fn failure_or_null(failure: Option<ActionFailure>) -> Outcome {
    match failure {
        None => Ok(Value::Null),
        Some(f) => Err(Refusal::Failed(f.to_string())),
    }
}

fn number(v: &Value, key: &str) -> Option<f64> {
    v.get(key).and_then(Value::as_f64)
}

fn show(v: Option<f64>) -> String {
    v.map_or_else(|| "?".into(), |v| v.to_string())
}

fn object_id(a: &Value) -> std::result::Result<ObjectId, Refusal> {
    match a.get("objectId").and_then(Value::as_str) {
        Some(id) => Ok(ObjectId(id.to_string())),
        None => Err(Refusal::Invalid(
            "MissingArguments",
            format!(
                "{} needs objectId (screen coordinates are not supported)",
                a.get("action")
                    .and_then(Value::as_str)
                    .unwrap_or("the action")
            ),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use envs::alfred::read_records;
    use std::path::Path;

    fn data() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/alfred")
    }

    fn standin() -> (StandIn, Trajectory) {
        let layouts = Layouts::load(&data().join("layouts.json.gz")).unwrap();
        let constants = Constants::load(&data().join("constants.json")).unwrap();
        let records = read_records(&data().join("valid_seen.jsonl.gz")).unwrap();
        let first = records[0].parse().unwrap();
        let s = StandIn::new(
            Arc::new(layouts),
            Arc::new(constants),
            [Arc::new(first.clone())],
        );
        (s, first)
    }

    /// Decode a reply: the agent's metadata and the field types sent.
    fn decode(fields: &[(Field, Vec<u8>)]) -> (Value, Vec<Field>) {
        assert_eq!(fields[0].0, Field::Metadata);
        let message: Value = rmp_serde::from_slice(&fields[0].1).unwrap();
        let kinds = fields.iter().map(|(f, _)| *f).collect();
        (message, kinds)
    }

    fn agent(message: &Value) -> &Value {
        &message["agents"][0]
    }

    #[test]
    fn a_restore_of_a_recorded_scene_rebuilds_it_and_actions_answer_like_thor() {
        let (mut s, t) = standin();
        let (hello, kinds) = decode(&s.hello().unwrap());
        assert_eq!(hello["sequenceId"], 0);
        assert_eq!(kinds, [Field::Metadata, Field::Rgb]);

        let reply = |s: &mut StandIn, a: Value| decode(&s.handle(&a).unwrap());
        let scene = format!("FloorPlan{}", t.scene.scene_num);
        let (m, _) = reply(
            &mut s,
            json!({"action": "Reset", "sceneName": scene, "sequenceId": 0}),
        );
        assert_eq!(agent(&m)["sceneName"], format!("{scene}"));
        let (m, kinds) = reply(
            &mut s,
            json!({"action": "Initialize", "renderDepthImage": true,
                   "renderInstanceSegmentation": true, "sequenceId": 1}),
        );
        assert!(agent(&m)["lastActionSuccess"].as_bool().unwrap());
        assert_eq!(
            kinds,
            [Field::Metadata, Field::Rgb, Field::Depth, Field::Ids]
        );
        assert!(
            !t.scene.object_toggles.is_empty(),
            "a look_at task: lamps off"
        );
        let toggles = serde_json::to_value(&t.scene.object_toggles).unwrap();
        reply(
            &mut s,
            json!({"action": "SetObjectToggles", "objectToggles": toggles, "sequenceId": 2}),
        );
        let poses = serde_json::to_value(&t.scene.object_poses).unwrap();
        let (m, _) = reply(
            &mut s,
            json!({"action": "SetObjectPoses", "objectPoses": poses, "sequenceId": 3}),
        );
        assert!(agent(&m)["lastActionSuccess"].as_bool().unwrap());
        assert_eq!(s.matched_recording(), Some(t.task.as_str()));
        let init = &t.scene.init_action;
        let (m, _) = reply(
            &mut s,
            json!({"action": "TeleportFull", "x": init.x, "y": init.y, "z": init.z,
                   "rotation": {"y": init.rotation}, "horizon": init.horizon, "sequenceId": 4}),
        );
        let a = agent(&m);
        assert_eq!(m["sequenceId"], 4);
        assert_eq!(a["agent"]["position"]["x"].as_f64(), Some(init.x));
        assert_eq!(a["agent"]["cameraHorizon"].as_f64(), Some(init.horizon));
        // Every pickupable of the recording is in the metadata, under THOR's objectId rule.
        let ids: Vec<&str> = a["objects"]
            .as_array()
            .unwrap()
            .iter()
            .map(|o| o["objectId"].as_str().unwrap())
            .collect();
        for p in &t.scene.object_poses {
            let ty = p.object_name.split('_').next().unwrap();
            let id = ObjectId::at(ty, [p.position.x, p.position.y, p.position.z]);
            assert!(ids.contains(&id.as_str()), "{id} missing");
        }
        // A 5.x LookDown without degrees turns 30°.
        let (m, _) = reply(&mut s, json!({"action": "LookDown", "sequenceId": 5}));
        assert_eq!(
            agent(&m)["agent"]["cameraHorizon"].as_f64(),
            Some(init.horizon + 30.0)
        );
        // A refused action is a failure without an error code.
        let (m, _) = reply(
            &mut s,
            json!({"action": "PickupObject", "objectId": "Nothing|+00.00|+00.00|+00.00", "sequenceId": 6}),
        );
        assert_eq!(agent(&m)["lastActionSuccess"], false);
        assert_eq!(agent(&m)["errorCode"], Value::Null);
        assert!(agent(&m)["errorMessage"]
            .as_str()
            .unwrap()
            .contains("no object Nothing|"));
    }

    #[test]
    fn bad_requests_get_thor_error_codes_and_the_expected_sequence_id() {
        let (mut s, _) = standin();
        let code = |fields: &[(Field, Vec<u8>)]| {
            let (m, _) = decode(fields);
            (
                m["sequenceId"].as_i64().unwrap(),
                agent(&m)["errorCode"].clone(),
                agent(&m)["errorMessage"].as_str().unwrap().to_string(),
            )
        };
        let (seq, c, msg) = code(&s.handle_json(b"{\"action\": \"MoveAhead\", NaN").unwrap());
        assert_eq!((seq, c), (1, json!("InvalidArgument")));
        assert!(msg.contains("not valid JSON"), "{msg}");
        // Extremes that once overflowed (a debug build panicked): the last sequence id, and
        // a look of a trillion degrees.
        let (seq, _, _) = code(
            &s.handle(&json!({"action": "Crouch", "sequenceId": i64::MAX}))
                .unwrap(),
        );
        assert_eq!(seq, i64::MAX);
        let (seq, c, _) = code(&s.handle_json(b"not json").unwrap());
        assert_eq!((seq, c), (i64::MIN, json!("InvalidArgument")));
        let (seq, c, msg) = code(
            &s.handle(&json!({"action": "MoveAhead", "sequenceId": 7}))
                .unwrap(),
        );
        assert_eq!((seq, c), (7, json!("InvalidAction")));
        assert!(msg.contains("send Reset first"), "{msg}");
        let (_, c, msg) = code(
            &s.handle(&json!({"action": "Reset", "sceneName": "FloorPlan9999", "sequenceId": 0}))
                .unwrap(),
        );
        assert_eq!(c, json!("InvalidArgument"));
        assert!(msg.contains("FloorPlan9999"), "{msg}");
        let (_, c, msg) = code(
            &s.handle(&json!({"action": "ChangeResolution", "x": 640, "y": 480, "sequenceId": 1}))
                .unwrap(),
        );
        assert_eq!(c, json!("InvalidArgument"));
        assert!(msg.contains("300×300") && msg.contains("640×480"), "{msg}");
        s.handle(&json!({"action": "Reset", "sceneName": "FloorPlan1", "sequenceId": 0}))
            .unwrap();
        let (_, c, msg) = code(
            &s.handle(&json!({"action": "Crouch", "sequenceId": 1}))
                .unwrap(),
        );
        assert_eq!(c, json!("InvalidAction"));
        assert!(msg.contains("Crouch"), "{msg}");
        let (_, c, msg) = code(
            &s.handle(&json!({"action": "LookDown", "degrees": 1.5e13, "sequenceId": 2}))
                .unwrap(),
        );
        assert_eq!(c, json!("InvalidArgument"));
        assert!(msg.contains("degrees"), "{msg}");
        let (_, c, _) = code(
            &s.handle(&json!({"action": "OpenObject", "sequenceId": 2}))
                .unwrap(),
        );
        assert_eq!(c, json!("MissingArguments"));
        let (_, c, msg) = code(
            &s.handle(&json!({"action": "Initialize", "gridSize": 0.1, "sequenceId": 3}))
                .unwrap(),
        );
        assert_eq!(c, json!("InvalidArgument"));
        assert!(msg.contains("gridSize 0.1"), "{msg}");
        // An unrecorded scene is still built: furniture from the layout, no small objects.
        let (m, _) = decode(
            &s.handle(&json!({"action": "SetObjectPoses", "objectPoses": [], "sequenceId": 4}))
                .unwrap(),
        );
        assert_eq!(agent(&m)["lastActionSuccess"], true);
        assert_eq!(s.matched_recording(), None);
        assert!(agent(&m)["objects"]
            .as_array()
            .unwrap()
            .iter()
            .all(|o| o["pickupable"] == false));
    }
}
