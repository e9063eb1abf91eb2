//! The 3D tokens the model reads: voxel features at a coarse grid, object voxels only, capped.
//!
//! The paper feeds every 0.18 m voxel to a 7B model; the `tiny` CPU backbone cannot afford a
//! thousand tokens per query, so queries use a coarser grid and keep the voxels whose largest
//! cluster is an object (floor and walls say little about a plan), the best-supported first.

use envs::Observation;

use crate::error::Result;
use crate::points::{Coordinates, FramePoints};
use crate::semantic::SemanticTable;
use crate::voxels::{FrameVoxels, SceneMemory, VoxelFeature, VoxelKey, Voxelizer};

/// Grid of the query tokens.
pub const TOKEN_RESOLUTION_M: f32 = 0.5;
/// At most this many 3D tokens per query.
pub const MAX_TOKENS: usize = 64;

/// Turns frames into frame tokens and a scene memory into scene tokens.
#[derive(Clone)]
pub struct Tokenizer3d {
    voxelizer: Voxelizer,
    table: SemanticTable,
    /// Table rows that are room structure, not objects.
    structure: Vec<u16>,
}

impl Tokenizer3d {
    pub fn new(table: SemanticTable) -> Result<Tokenizer3d> {
        let structure = ["Floor", "Wall"]
            .iter()
            .filter_map(|c| table.index_of(c).map(|i| i as u16))
            .collect();
        Ok(Tokenizer3d {
            voxelizer: Voxelizer::new(TOKEN_RESOLUTION_M)?,
            table,
            structure,
        })
    }

    pub fn table(&self) -> &SemanticTable {
        &self.table
    }

    /// Length of one token's feature vector (semantic + colour + position).
    pub fn feature_dim(&self) -> usize {
        self.table.dim + 6
    }

    /// The voxels of one frame, in world coordinates (for the scene memory).
    pub fn frame_voxels(&mut self, obs: &Observation) -> Result<FrameVoxels> {
        let points = FramePoints::from_observation_in(obs, &self.table, Coordinates::World)?;
        Ok(self.voxelizer.voxelize(&points))
    }

    /// A fresh scene memory on the token grid.
    pub fn memory(&self) -> Result<SceneMemory> {
        SceneMemory::new(TOKEN_RESOLUTION_M)
    }

    /// Frame tokens, positions in camera coordinates (the egocentric query).
    pub fn frame_features(&mut self, obs: &Observation) -> Result<Vec<f32>> {
        let points = FramePoints::from_observation_in(obs, &self.table, Coordinates::Camera)?;
        let v = self.voxelizer.voxelize(&points);
        Ok(self.features(v.keys.iter().copied().zip(&v.features)))
    }

    /// Scene tokens from the memory, positions in world coordinates (the planning query).
    pub fn scene_features(&self, memory: &SceneMemory) -> Vec<f32> {
        self.features(memory.tokens().into_iter())
    }

    /// Object voxels, the `MAX_TOKENS` with most points, written in key order.
    fn features<'a>(&self, voxels: impl Iterator<Item = (VoxelKey, &'a VoxelFeature)>) -> Vec<f32> {
        let mut kept: Vec<(VoxelKey, &VoxelFeature)> = voxels
            .filter(|(_, f)| !self.structure.contains(&f.dominant_class()))
            .collect();
        kept.sort_by(|a, b| b.1.points.cmp(&a.1.points).then(a.0.cmp(&b.0)));
        kept.truncate(MAX_TOKENS);
        kept.sort_by_key(|(k, _)| *k);
        let mut out = Vec::with_capacity(kept.len() * self.feature_dim());
        for (_, f) in kept {
            f.write_vector(&self.table, &mut out);
        }
        out
    }
}
