//! `traj_data.json`, typed (docs/alfred.md §2). The compact `*.jsonl.gz` lines have the same
//! fields plus `task` and `split`, so one type reads both.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// `<task folder>/<trial>`; filled from the directory names for an original tree.
    #[serde(default)]
    pub task: String,
    #[serde(default)]
    pub split: String,
    pub task_id: String,
    /// `None` for test trajectories.
    #[serde(default)]
    pub task_type: Option<String>,
    pub scene: Scene,
    #[serde(default)]
    pub pddl_params: Option<PddlParams>,
    #[serde(default)]
    pub plan: Option<Plan>,
    pub turk_annotations: TurkAnnotations,
}

impl Trajectory {
    /// A trajectory that only describes a scene (no task, no plan, no annotations): what a
    /// client that sets a scene up through AI2-THOR's actions gives the simulator.
    pub fn from_scene(task: &str, scene: Scene) -> Trajectory {
        Trajectory {
            task: task.to_string(),
            split: String::new(),
            task_id: String::new(),
            task_type: None,
            scene,
            pddl_params: None,
            plan: None,
            turk_annotations: TurkAnnotations { anns: Vec::new() },
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    #[serde(default)]
    pub dirty_and_empty: bool,
    pub floor_plan: String,
    pub scene_num: i64,
    pub init_action: InitAction,
    #[serde(default)]
    pub object_poses: Vec<ObjectPose>,
    #[serde(default)]
    pub object_toggles: Vec<ObjectToggle>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InitAction {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub rotation: f64,
    pub horizon: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Xyz {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct ObjectPose {
    pub object_name: String,
    pub position: Xyz,
    pub rotation: Xyz,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct ObjectToggle {
    pub object_type: String,
    pub is_on: bool,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PddlParams {
    pub object_target: String,
    #[serde(default)]
    pub parent_target: String,
    #[serde(default)]
    pub toggle_target: String,
    #[serde(default)]
    pub mrecep_target: String,
    #[serde(default)]
    pub object_sliced: bool,
}

impl PddlParams {
    /// Parameters by their class names (`""`: none).
    pub fn new(object: &str, parent: &str, toggle: &str, mrecep: &str, sliced: bool) -> Self {
        PddlParams {
            object_target: object.into(),
            parent_target: parent.into(),
            toggle_target: toggle.into(),
            mrecep_target: mrecep.into(),
            object_sliced: sliced,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    pub high_pddl: Vec<HighPddl>,
    pub low_actions: Vec<LowAction>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HighPddl {
    pub high_idx: usize,
    pub discrete_action: HighDiscreteAction,
    pub planner_action: PlannerAction,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HighDiscreteAction {
    pub action: String,
    #[serde(default)]
    pub args: Vec<String>,
}

/// `[Type, [x, x, z, z, y, y]]` in metres × 4 (docs/alfred.md §2.1).
pub type Coordinate = (String, Vec<f64>);

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct PlannerAction {
    pub action: String,
    #[serde(default)]
    pub object_id: Option<String>,
    #[serde(default)]
    pub receptacle_object_id: Option<String>,
    #[serde(default)]
    pub coordinate_object_id: Option<Coordinate>,
    #[serde(default)]
    pub coordinate_receptacle_object_id: Option<Coordinate>,
    #[serde(default)]
    pub location: Option<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LowAction {
    pub high_idx: usize,
    pub api_action: ApiAction,
    pub discrete_action: LowDiscreteAction,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct ApiAction {
    pub action: String,
    #[serde(default)]
    pub object_id: Option<String>,
    #[serde(default)]
    pub receptacle_object_id: Option<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LowDiscreteAction {
    pub action: String,
    #[serde(default)]
    pub args: serde_json::Value,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TurkAnnotations {
    pub anns: Vec<Annotation>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Annotation {
    pub task_desc: String,
    #[serde(default)]
    pub high_descs: Vec<String>,
}

/// A coordinate field → (type, metres).
pub fn coordinate_position(coordinate: &Coordinate) -> Option<(&str, [f64; 3])> {
    let (kind, v) = coordinate;
    (v.len() == 6).then(|| (kind.as_str(), [v[0] / 4.0, v[4] / 4.0, v[2] / 4.0]))
}
