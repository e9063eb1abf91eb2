//! `planner`: Scene-LLM itself. Today its input side — frames lifted to 3D points, the hybrid
//! point-voxel scene representation with the visibility-mask update, and the semantic class
//! table; the projection, the Llama backbone, prompts, training and decoding build on it.

pub mod backbone;
pub mod data;
pub mod decode;
pub mod error;
pub mod goal_parse;
pub mod goal_steps;
pub mod loop_data;
pub mod model;
pub mod pca;
pub mod points;
pub mod prompt;
pub mod saw;
pub mod semantic;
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
