//! An [`Env`] backed by AI2-THOR's Python client (`ai2thor.controller.Controller`), through an
//! embedded interpreter. The version-specific calls live in `glue.py`; this side sends ALFRED's
//! actions, keeps the last event, and turns it into observations and goal state.

pub mod config;
pub mod event;

use std::collections::HashMap;
use std::ffi::CString;

use envs::alfred::Episode;
use envs::geometry::{HORIZON_MAX_DEG, HORIZON_MIN_DEG};
use envs::render::{Frame, FIRST_OBJECT, INSTANCE_FLOOR, INSTANCE_NONE, INSTANCE_WALL};
use envs::{Action, ActionFailure, Env, EnvError, Instance, ObjectId, Observation, Pose};
use envs::{StepOutcome, WorldState};
use numpy::ndarray::ArrayView3;
use numpy::{PyReadonlyArray2, PyReadonlyArray3};
use pyo3::prelude::*;
use pyo3::types::PyList;
use serde_json::{json, Value};

pub use config::ThorConfig;
use event::{EventState, Marks};

use crate::error::{BridgeError, Result};

const GLUE: &str = include_str!("glue.py");

fn python_error(py: Python<'_>, e: &PyErr) -> BridgeError {
    let kind = e
        .get_type(py)
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "Exception".into());
    BridgeError::Python {
        kind,
        message: e.value(py).to_string(),
    }
}

/// The config's folders, then an active virtual environment's site-packages (an embedded
/// interpreter ignores `VIRTUAL_ENV`).
fn search_path(config: &ThorConfig) -> Vec<std::path::PathBuf> {
    let mut dirs = config.python_path.clone();
    if let Some(venv) = std::env::var_os("VIRTUAL_ENV") {
        let lib = std::path::Path::new(&venv).join("lib");
        if let Ok(entries) = std::fs::read_dir(&lib) {
            for entry in entries.flatten() {
                let site = entry.path().join("site-packages");
                if entry.file_name().to_string_lossy().starts_with("python") && site.is_dir() {
                    dirs.push(site);
                }
            }
        }
    }
    dirs
}

/// AI2-THOR as an ALFRED environment.
pub struct ThorEnv {
    config: ThorConfig,
    glue: Py<PyModule>,
    controller: Option<Py<PyAny>>,
    /// The last event (frames are read from it on demand).
    event: Option<Py<PyAny>>,
    state: EventState,
    marks: Marks,
    version: String,
}

impl ThorEnv {
    /// Import ai2thor and start a controller. A missing or unsupported ai2thor is
    /// [`BridgeError::Unavailable`].
    pub fn start(config: ThorConfig) -> Result<ThorEnv> {
        let (glue, version) = Python::attach(|py| -> Result<(Py<PyModule>, String)> {
            let err = |e: PyErr| python_error(py, &e);
            let sys_path = py
                .import("sys")
                .and_then(|s| s.getattr("path"))
                .map_err(err)?;
            for (i, dir) in search_path(&config).iter().enumerate() {
                sys_path
                    .call_method1("insert", (i, dir.display().to_string()))
                    .map_err(err)?;
            }
            let code = CString::new(GLUE).map_err(|e| BridgeError::Event(e.to_string()))?;
            let glue =
                PyModule::from_code(py, &code, c"scene_llm_thor_glue.py", c"scene_llm_thor_glue")
                    .map_err(|e| {
                    let e = python_error(py, &e);
                    match &e {
                        BridgeError::Python { kind, message } if kind == "ModuleNotFoundError" => {
                            BridgeError::Unavailable(format!(
                                "{message} (pip install ai2thor, and put its site-packages in \
                                 the config's python_path when it is a virtual environment)"
                            ))
                        }
                        _ => e,
                    }
                })?;
            let version: String = glue
                .getattr("version")
                .and_then(|f| f.call0())
                .and_then(|v| v.extract())
                .map_err(err)?;
            Ok((glue.unbind(), version))
        })?;
        let major = version
            .split('.')
            .next()
            .and_then(|m| m.parse::<u32>().ok());
        if !matches!(major, Some(2) | Some(5)) {
            return Err(BridgeError::Unavailable(format!(
                "ai2thor {version} is not supported (2.1.0, which ALFRED pins, and 5.x are)"
            )));
        }
        let mut env = ThorEnv {
            config,
            glue,
            controller: None,
            event: None,
            state: EventState::default(),
            marks: Marks::default(),
            version,
        };
        env.launch()?;
        Ok(env)
    }

    /// The ai2thor version in use.
    pub fn version(&self) -> &str {
        &self.version
    }

    fn launch(&mut self) -> Result<()> {
        let config = serde_json::to_string(&json!({
            "executable": self.config.executable,
            "x_display": self.config.x_display,
            "platform": self.config.platform,
            "width": self.config.width,
            "height": self.config.height,
            "quality": self.config.quality,
            "home": self.config.home,
            "server_timeout_s": self.config.server_timeout_s,
        }))
        .map_err(|e| BridgeError::Event(e.to_string()))?;
        let controller = Python::attach(|py| {
            self.glue
                .bind(py)
                .getattr("start")
                .and_then(|f| f.call1((config,)))
                .map(Bound::unbind)
                .map_err(|e| python_error(py, &e))
        })?;
        self.controller = Some(controller);
        Ok(())
    }

    fn stop(&mut self) {
        if let Some(c) = self.controller.take() {
            Python::attach(|py| {
                // Nothing to do about a controller that will not stop: it is dropped anyway.
                let _ = c.bind(py).call_method0("stop");
            });
        }
        self.event = None;
    }

    /// Call a glue function with the controller and a JSON argument; keep the event.
    fn call(&mut self, function: &str, argument: String) -> Result<()> {
        let Some(controller) = &self.controller else {
            return Err(BridgeError::Unavailable(
                "the controller was stopped".into(),
            ));
        };
        let called = Python::attach(|py| -> Result<(Py<PyAny>, String)> {
            let err = |e: PyErr| python_error(py, &e);
            let glue = self.glue.bind(py);
            let event = glue
                .getattr(function)
                .and_then(|f| f.call1((controller.bind(py), argument)))
                .map_err(err)?;
            let metadata: String = glue
                .getattr("metadata")
                .and_then(|f| f.call1((&event,)))
                .and_then(|m| m.extract())
                .map_err(err)?;
            Ok((event.unbind(), metadata))
        });
        let (event, metadata) = match called {
            Ok(pair) => pair,
            Err(e) => {
                // A broken controller (crashed, hung): start a fresh one at the next reset.
                self.stop();
                return Err(e);
            }
        };
        let value: Value = serde_json::from_str(&metadata)
            .map_err(|e| BridgeError::Event(format!("metadata is not JSON: {e}")))?;
        self.state = event::parse(&value)?;
        self.event = Some(event);
        Ok(())
    }

    fn send(&mut self, action: Value) -> Result<()> {
        self.call("step", action.to_string())
    }

    fn look_action(&self, degrees: i32) -> Result<Value> {
        let Some(event) = &self.event else {
            return Err(BridgeError::Unavailable("no event yet".into()));
        };
        Python::attach(|py| -> Result<Value> {
            let err = |e: PyErr| python_error(py, &e);
            let glue = self.glue.bind(py);
            let action = glue
                .getattr("look_action")
                .and_then(|f| f.call1((event.bind(py), degrees)))
                .map_err(err)?;
            let text: String = py
                .import("json")
                .and_then(|j| j.call_method1("dumps", (action,)))
                .and_then(|s| s.extract())
                .map_err(err)?;
            serde_json::from_str(&text).map_err(|e| BridgeError::Event(e.to_string()))
        })
    }

    fn thor_action(&self, action: &Action) -> Result<std::result::Result<Value, ActionFailure>> {
        let object = |name: &str, id: &ObjectId| json!({"action": name, "objectId": id.0});
        Ok(Ok(match action {
            Action::MoveAhead => {
                json!({"action": "MoveAhead", "moveMagnitude": 0.25, "forceAction": true})
            }
            Action::RotateLeft => json!({"action": "RotateLeft", "forceAction": true}),
            Action::RotateRight => json!({"action": "RotateRight", "forceAction": true}),
            Action::LookUp | Action::LookDown => {
                let degrees = if *action == Action::LookUp { -15 } else { 15 };
                let horizon_deg = self.state.pose.horizon_deg + degrees;
                if !(HORIZON_MIN_DEG..=HORIZON_MAX_DEG).contains(&horizon_deg) {
                    return Ok(Err(ActionFailure::HorizonLimit { horizon_deg }));
                }
                self.look_action(degrees)?
            }
            Action::Pickup(id) => object("PickupObject", id),
            Action::Put(recep) => {
                let Some(held) = self.state.inventory.first() else {
                    return Ok(Err(ActionFailure::HandEmpty));
                };
                if self.version.starts_with("2.") {
                    json!({"action": "PutObject", "objectId": held.0, "receptacleObjectId": recep.0,
                           "forceAction": true, "placeStationary": true})
                } else {
                    json!({"action": "PutObject", "objectId": recep.0,
                           "forceAction": true, "placeStationary": true})
                }
            }
            Action::Open(id) => {
                json!({"action": "OpenObject", "objectId": id.0, "moveMagnitude": 1.0})
            }
            Action::Close(id) => {
                json!({"action": "CloseObject", "objectId": id.0, "forceAction": true})
            }
            Action::ToggleOn(id) => object("ToggleObjectOn", id),
            Action::ToggleOff(id) => object("ToggleObjectOff", id),
            Action::Slice(id) => {
                // ALFRED checks the knife in Python (env/thor_env.py).
                if !self
                    .state
                    .inventory
                    .iter()
                    .any(|h| h.object_type().contains("Knife"))
                {
                    return Ok(Err(ActionFailure::NoKnife));
                }
                object("SliceObject", id)
            }
        }))
    }

    fn observation(&self) -> Result<Observation> {
        let Some(event) = &self.event else {
            return Err(BridgeError::Unavailable("no event yet".into()));
        };
        let pose = self.state.pose;
        Python::attach(|py| -> Result<Observation> {
            let err = |e: PyErr| python_error(py, &e);
            let frames = self
                .glue
                .bind(py)
                .getattr("frames")
                .and_then(|f| f.call1((event.bind(py),)))
                .map_err(err)?;
            let missing = |what: &str| BridgeError::Event(format!("the event has no {what}"));
            let rgb = frames.get_item(0).map_err(err)?;
            let depth = frames.get_item(1).map_err(err)?;
            let ids = frames.get_item(2).map_err(err)?;
            if rgb.is_none() || depth.is_none() || ids.is_none() {
                return Err(missing("RGB, depth or instance frame (render flags off?)"));
            }
            // Views into numpy's buffers (flipped, strided): read once into our frame.
            let rgb: PyReadonlyArray3<u8> = rgb.extract().map_err(err)?;
            let depth: PyReadonlyArray2<f32> = depth.extract().map_err(err)?;
            let ids: PyReadonlyArray3<u8> = ids.extract().map_err(err)?;
            let (rgb, depth, ids) = (rgb.as_array(), depth.as_array(), ids.as_array());
            let (height, width, _) = rgb.dim();
            if depth.dim() != (height, width) || ids.dim().0 != height || ids.dim().1 != width {
                return Err(BridgeError::Event(format!(
                    "frame sizes differ: rgb {:?}, depth {:?}, ids {:?}",
                    rgb.dim(),
                    depth.dim(),
                    ids.dim()
                )));
            }
            let colors = frames
                .get_item(3)
                .and_then(|c| c.cast_into::<PyList>().map_err(Into::into))
                .map_err(err)?;
            let by_color = names_by_color(py, &colors)?;
            let mut instances = fixed_instances();
            let mut frame = Frame {
                width,
                height,
                rgb: rgb.iter().copied().collect(),
                depth_m: depth.iter().copied().collect(),
                instance: Vec::with_capacity(width * height),
            };
            debug_assert_eq!(FIRST_OBJECT as usize, instances.len());
            label_pixels(ids, &by_color, &mut instances, &mut frame.instance);
            Ok(Observation {
                pose,
                camera: pose.camera(),
                frame,
                instances,
            })
        })
    }
}

/// THOR's colour table as one name per colour: THOR lists instances by objectId and classes
/// by name; keep the instance.
fn names_by_color(py: Python<'_>, colors: &Bound<'_, PyList>) -> Result<HashMap<[u8; 3], String>> {
    let mut by_color: HashMap<[u8; 3], String> = HashMap::new();
    for entry in colors.iter() {
        let (color, name): (Vec<u8>, String) = entry.extract().map_err(|e| python_error(py, &e))?;
        if let [r, g, b] = color[..] {
            by_color
                .entry([r, g, b])
                .and_modify(|n| {
                    if name.contains('|') {
                        *n = name.clone();
                    }
                })
                .or_insert(name);
        }
    }
    Ok(by_color)
}

/// The instances every frame's table starts with: nothing, the floor and the walls.
fn fixed_instances() -> Vec<Instance> {
    vec![
        Instance {
            object: None,
            class: "Nothing".into(),
        },
        Instance {
            object: None,
            class: "Floor".into(),
        },
        Instance {
            object: None,
            class: "Wall".into(),
        },
    ]
}

/// Each pixel's instance in the id frame `ids` (rows of RGB colours, row by row), pushed onto
/// `out`; an object's first pixel adds it to `instances`.
fn label_pixels(
    ids: ArrayView3<'_, u8>,
    by_color: &HashMap<[u8; 3], String>,
    instances: &mut Vec<Instance>,
    out: &mut Vec<u32>,
) {
    let mut index: HashMap<[u8; 3], u32> = HashMap::new();
    // Runs of one colour are the rule: look the table up only when the colour changes.
    let mut last: Option<([u8; 3], u32)> = None;
    for row in ids.outer_iter() {
        for px in row.outer_iter() {
            let c = [px[0], px[1], px[2]];
            if let Some((lc, li)) = last {
                if lc == c {
                    out.push(li);
                    continue;
                }
            }
            let i = *index.entry(c).or_insert_with(|| match by_color.get(&c) {
                None => INSTANCE_NONE,
                Some(name) => instance_of_name(name, instances),
            });
            last = Some((c, i));
            out.push(i);
        }
    }
}

/// The instance a colour's name stands for: the floor, a wall, or a new entry of `instances`
/// (an object by its id, or a class by its name).
fn instance_of_name(name: &str, instances: &mut Vec<Instance>) -> u32 {
    let class = name.split('|').next().unwrap_or(name);
    if class == "Floor" && !name.contains('|') || name == "Floor" {
        INSTANCE_FLOOR
    } else if class == "Wall" {
        INSTANCE_WALL
    } else {
        let id = ObjectId(name.to_string());
        let class = if name.contains('|') {
            id.object_type().to_string()
        } else {
            name.to_string()
        };
        instances.push(Instance {
            object: name.contains('|').then_some(id),
            class,
        });
        (instances.len() - 1) as u32
    }
}

impl Drop for ThorEnv {
    fn drop(&mut self) {
        // The embedded interpreter never runs atexit, where ai2thor would stop Unity.
        self.stop();
    }
}

fn backend(e: BridgeError) -> EnvError {
    EnvError::Backend {
        backend: "AI2-THOR".into(),
        message: e.to_string(),
    }
}

impl Env for ThorEnv {
    fn reset(&mut self, episode: &Episode) -> envs::Result<Pose> {
        if self.controller.is_none() {
            self.launch().map_err(backend)?;
        }
        let scene = serde_json::to_string(&episode.trajectory.scene)
            .map_err(|e| backend(BridgeError::Event(e.to_string())))?;
        self.marks = Marks::default();
        self.call("restore", scene).map_err(backend)?;
        if !self.state.success {
            return Err(backend(BridgeError::Event(format!(
                "{}: the start pose was refused: {}",
                episode.trajectory.task, self.state.error_message
            ))));
        }
        Ok(self.state.pose)
    }

    fn step(&mut self, action: &Action) -> envs::Result<StepOutcome> {
        let thor = match self.thor_action(action).map_err(backend)? {
            Ok(a) => a,
            Err(failure) => {
                return Ok(StepOutcome {
                    failure: Some(failure),
                    pose: self.state.pose,
                })
            }
        };
        let name = thor["action"].as_str().unwrap_or_default().to_string();
        self.send(thor).map_err(backend)?;
        if !self.state.success {
            return Ok(StepOutcome {
                failure: Some(ActionFailure::Thor {
                    message: self.state.error_message.clone(),
                }),
                pose: self.state.pose,
            });
        }
        if let Some(target) = action.target() {
            let dirty = self.marks.update(&name, target, &self.state);
            for id in dirty {
                // ALFRED's check_clean; a refusal leaves the object dirty, as in ALFRED.
                self.send(json!({"action": "CleanObject", "objectId": id.0, "forceAction": true}))
                    .map_err(backend)?;
            }
        }
        Ok(StepOutcome {
            failure: None,
            pose: self.state.pose,
        })
    }

    fn world_state(&self) -> envs::Result<WorldState> {
        if self.event.is_none() {
            return Err(EnvError::NotReset);
        }
        Ok(WorldState {
            agent: self.state.pose,
            objects: self.state.objects.clone(),
            inventory: self.state.inventory.clone(),
            heated: self.marks.heated.clone(),
            cooled: self.marks.cooled.clone(),
            cleaned: self.marks.cleaned.clone(),
        })
    }

    fn observe(&self) -> envs::Result<Observation> {
        if self.event.is_none() {
            return Err(EnvError::NotReset);
        }
        self.observation().map_err(backend)
    }
}
