//! `planner`: Scene-LLM itself — frames lifted to 3D points, the hybrid point-voxel scene
//! representation with the visibility-mask update, the semantic class table and the 3D
//! tokens; the projection, the Llama backbone and LoRA (`model`), prompts, the goal encoder
//! and parser, training data (`data`) and training (`train`), and inference (`scene_llm`).

pub mod backbone;
pub mod checkpoint;
pub mod data;
pub mod decode;
pub mod error;
pub mod goal_parse;
pub mod goal_steps;
pub mod loop_data;
pub mod model;
pub mod pca;
pub mod points;
pub mod progress;
pub mod prompt;
pub mod saw;
pub mod saw_draft;
pub mod scene_llm;
pub mod semantic;
pub mod step_classes;
pub mod supports;
pub mod symbolic;
pub mod text_encoder;
pub mod tokens;
pub mod train;
pub mod vocab;
pub mod voxels;

pub use error::{PlannerError, Result};
pub use points::FramePoints;
pub use semantic::SemanticTable;
pub use voxels::{FrameVoxels, SceneMemory, VoxelFeature, VoxelKey, Voxelizer};
