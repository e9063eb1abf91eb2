//! THOR's event metadata → the state ALFRED's goal checks read, and ALFRED's Python-side
//! bookkeeping (`ThorEnv.update_states`) of what was heated, cooled and cleaned.

use std::collections::BTreeSet;

use envs::{ObjectId, ObjectState, Pose};
use serde_json::Value;

use crate::error::{BridgeError, Result};

/// The parts of one event's metadata the agent reads.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EventState {
    pub pose: Pose,
    pub objects: Vec<ObjectState>,
    pub inventory: Vec<ObjectId>,
    pub success: bool,
    pub error_message: String,
}

fn field<'a>(v: &'a Value, key: &str, what: &str) -> Result<&'a Value> {
    v.get(key)
        .ok_or_else(|| BridgeError::Event(format!("{what} has no {key:?}")))
}

fn f64_of(v: &Value, key: &str, what: &str) -> Result<f64> {
    field(v, key, what)?
        .as_f64()
        .ok_or_else(|| BridgeError::Event(format!("{what}.{key} is not a number")))
}

fn flag(v: &Value, key: &str) -> bool {
    v.get(key).and_then(Value::as_bool).unwrap_or(false)
}

fn ids(v: &Value, key: &str) -> Vec<ObjectId> {
    v.get(key)
        .and_then(Value::as_array)
        .map(|list| {
            list.iter()
                .filter_map(Value::as_str)
                .map(|s| ObjectId(s.to_string()))
                .collect()
        })
        .unwrap_or_default()
}

fn xyz(v: &Value, what: &str) -> Result<[f64; 3]> {
    Ok([
        f64_of(v, "x", what)?,
        f64_of(v, "y", what)?,
        f64_of(v, "z", what)?,
    ])
}

pub fn parse(metadata: &Value) -> Result<EventState> {
    let agent = field(metadata, "agent", "metadata")?;
    let [x, y, z] = xyz(field(agent, "position", "agent")?, "agent.position")?;
    let rotation = f64_of(field(agent, "rotation", "agent")?, "y", "agent.rotation")?;
    let horizon = f64_of(agent, "cameraHorizon", "agent")?;
    let objects = field(metadata, "objects", "metadata")?
        .as_array()
        .ok_or_else(|| BridgeError::Event("metadata.objects is not a list".into()))?
        .iter()
        .map(|o| {
            let id = field(o, "objectId", "an object")?
                .as_str()
                .ok_or_else(|| BridgeError::Event("objectId is not a string".into()))?;
            let what = format!("object {id}");
            let object_type = field(o, "objectType", &what)?
                .as_str()
                .unwrap_or_default()
                .to_string();
            Ok(ObjectState {
                id: ObjectId(id.to_string()),
                object_type,
                position: xyz(field(o, "position", &what)?, &what)?,
                pickupable: flag(o, "pickupable"),
                receptacle: flag(o, "receptacle"),
                openable: flag(o, "openable"),
                toggleable: flag(o, "toggleable"),
                sliceable: flag(o, "sliceable"),
                is_open: flag(o, "isOpen"),
                is_toggled: flag(o, "isToggled"),
                is_sliced: flag(o, "isSliced"),
                is_dirty: flag(o, "isDirty"),
                visible: flag(o, "visible"),
                receptacle_object_ids: ids(o, "receptacleObjectIds"),
                parent_receptacles: ids(o, "parentReceptacles"),
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let inventory = metadata
        .get("inventoryObjects")
        .and_then(Value::as_array)
        .map(|list| {
            list.iter()
                .filter_map(|o| o.get("objectId").and_then(Value::as_str))
                .map(|s| ObjectId(s.to_string()))
                .collect()
        })
        .unwrap_or_default();
    Ok(EventState {
        pose: Pose::from_thor(x, y, z, rotation, horizon),
        objects,
        inventory,
        success: flag(metadata, "lastActionSuccess"),
        error_message: metadata
            .get("errorMessage")
            .and_then(Value::as_str)
            .unwrap_or_default()
            .to_string(),
    })
}

/// ALFRED's `update_states`: after a successful action, the contents of the first Microwave
/// turned on are heated, of the first Fridge closed cooled, and of the sink basin closest to a
/// faucet turned on cleaned.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Marks {
    pub heated: BTreeSet<ObjectId>,
    pub cooled: BTreeSet<ObjectId>,
    pub cleaned: BTreeSet<ObjectId>,
}

impl Marks {
    /// Returns the objects a faucet just rinsed that are still dirty (ALFRED then sends
    /// `CleanObject` for each).
    pub fn update(&mut self, action: &str, target: &ObjectId, state: &EventState) -> Vec<ObjectId> {
        let first = |class: &str| state.objects.iter().find(|o| o.object_type == class);
        let mut still_dirty = Vec::new();
        match action {
            "ToggleObjectOn" if target.as_str().contains("Faucet") => {
                let at = state
                    .objects
                    .iter()
                    .find(|o| &o.id == target)
                    .map(|o| o.position);
                let basin = at.and_then(|at| {
                    state
                        .objects
                        .iter()
                        .filter(|o| o.object_type == "SinkBasin")
                        .min_by(|a, b| {
                            distance(a.position, at).total_cmp(&distance(b.position, at))
                        })
                });
                if let Some(basin) = basin {
                    for id in &basin.receptacle_object_ids {
                        self.cleaned.insert(id.clone());
                        if state.objects.iter().any(|o| &o.id == id && o.is_dirty) {
                            still_dirty.push(id.clone());
                        }
                    }
                }
            }
            "ToggleObjectOn" if target.as_str().contains("Microwave") => {
                if let Some(m) = first("Microwave") {
                    self.heated.extend(m.receptacle_object_ids.iter().cloned());
                }
            }
            "CloseObject" if target.as_str().contains("Fridge") => {
                if let Some(f) = first("Fridge") {
                    self.cooled.extend(f.receptacle_object_ids.iter().cloned());
                }
            }
            _ => {}
        }
        still_dirty
    }
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn object(id: &str, ty: &str, pos: [f64; 3], contents: &[&str], dirty: bool) -> Value {
        json!({"objectId": id, "objectType": ty,
               "position": {"x": pos[0], "y": pos[1], "z": pos[2]},
               "receptacle": !contents.is_empty(), "receptacleObjectIds": contents,
               "parentReceptacles": null, "isDirty": dirty, "visible": true})
    }

    #[test]
    fn metadata_parses_into_goal_state_and_marks_follow_alfred() {
        let meta = json!({
            "agent": {"position": {"x": 1.25, "y": 0.9, "z": -0.5},
                      "rotation": {"x": 0.0, "y": 270.0, "z": 0.0}, "cameraHorizon": 30.0},
            "objects": [
                object("Faucet|+01.00|+01.00|+01.00", "Faucet", [1.0, 1.0, 1.0], &[], false),
                object("Sink|+03.00|+00.90|+01.00|SinkBasin", "SinkBasin", [3.0, 0.9, 1.0], &["Cup|1"], false),
                object("Sink|+01.10|+00.90|+01.00|SinkBasin", "SinkBasin", [1.1, 0.9, 1.0], &["Mug|1"], false),
                object("Mug|1", "Mug", [1.1, 0.9, 1.0], &[], true),
                object("Microwave|a", "Microwave", [0.0, 1.0, 0.0], &["Apple|1"], false),
                object("Microwave|b", "Microwave", [5.0, 1.0, 0.0], &["Apple|2"], false),
            ],
            "inventoryObjects": [{"objectId": "Knife|1", "objectType": "Knife"}],
            "lastActionSuccess": false, "errorMessage": "blocked",
        });
        let s = parse(&meta).unwrap();
        assert_eq!(s.pose.cell, (5, -2));
        assert_eq!(s.pose.heading, 3);
        assert_eq!(s.pose.horizon_deg, 30);
        assert_eq!(s.inventory, vec![ObjectId("Knife|1".into())]);
        assert!(!s.success);
        assert_eq!(s.error_message, "blocked");
        assert!(s.objects[3].is_dirty && s.objects[1].receptacle);
        assert!(s.objects[0].receptacle_object_ids.is_empty());

        let mut marks = Marks::default();
        // The closer basin (0.1 m) holds the mug, which is still dirty.
        let dirty = marks.update(
            "ToggleObjectOn",
            &ObjectId("Faucet|+01.00|+01.00|+01.00".into()),
            &s,
        );
        assert_eq!(dirty, vec![ObjectId("Mug|1".into())]);
        assert!(marks.cleaned.contains(&ObjectId("Mug|1".into())));
        assert!(!marks.cleaned.contains(&ObjectId("Cup|1".into())));
        // The *first* microwave's contents, whichever was turned on.
        marks.update("ToggleObjectOn", &ObjectId("Microwave|b".into()), &s);
        assert_eq!(
            marks.heated.iter().map(|i| i.as_str()).collect::<Vec<_>>(),
            ["Apple|1"]
        );
        assert!(marks.cooled.is_empty());
    }

    #[test]
    fn missing_fields_are_named() {
        let e = parse(&json!({"agent": {"position": {"x": 0.0, "y": 0.0}}})).unwrap_err();
        assert!(e.to_string().contains("\"z\""), "{e}");
    }
}
