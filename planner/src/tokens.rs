//! The 3D tokens the model reads: voxel features on the paper's 0.18 m grid, object voxels
//! only, capped ([`TokenRecipe::PAPER`]; checkpoints record their recipe).
//!
//! The paper feeds every voxel to a 7B model; the `tiny` CPU backbone cannot afford the ~500 a
//! look-around sees per query, so a query keeps `MAX_TOKENS` voxels whose largest cluster is an
//! object (floor and walls say little about a plan), chosen so that small objects survive the
//! cap: first the largest voxel of every object class, then the voxel each of those rests on,
//! then the rest by point count. Keeping only the best-supported voxels, or a coarser grid,
//! leaves the furniture: the task's object is then missing from most look-arounds' tokens.

use envs::Observation;
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::points::{Coordinates, FramePoints};
use crate::semantic::SemanticTable;
use crate::voxels::{FrameVoxels, SceneMemory, VoxelFeature, VoxelKey, Voxelizer};

/// At most this many 3D tokens per query.
pub const MAX_TOKENS: usize = 64;

/// Which voxels become tokens when there are more than `MAX_TOKENS`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TokenChoice {
    /// The voxels with most points.
    MostPoints,
    /// Every class once and what it rests on, then by points ([`choose_tokens`]).
    ClassesFirst,
}

/// How a checkpoint's 3D tokens are made; recorded in its `state.json`, since a model only
/// reads the tokens it was trained on.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TokenRecipe {
    pub resolution_m: f32,
    pub choice: TokenChoice,
}

impl TokenRecipe {
    /// The paper's 0.18 m grid, classes first.
    pub const PAPER: TokenRecipe = TokenRecipe {
        resolution_m: crate::voxels::DEFAULT_RESOLUTION_M,
        choice: TokenChoice::ClassesFirst,
    };
    /// A 0.5 m grid, most points first: what checkpoints made before the recipe was recorded
    /// read.
    pub const COARSE: TokenRecipe = TokenRecipe {
        resolution_m: 0.5,
        choice: TokenChoice::MostPoints,
    };

    /// The recipe of a `state.json` that names none.
    pub fn unrecorded() -> TokenRecipe {
        TokenRecipe::COARSE
    }

    /// The recipe in words, as `train --tokens` names it.
    pub fn name(&self) -> String {
        if *self == TokenRecipe::PAPER {
            format!("paper ({} m grid, classes first)", self.resolution_m)
        } else if *self == TokenRecipe::COARSE {
            format!("coarse ({} m grid, most points first)", self.resolution_m)
        } else {
            let choice = match self.choice {
                TokenChoice::ClassesFirst => "classes first",
                TokenChoice::MostPoints => "most points first",
            };
            format!("a {} m grid, {choice}", self.resolution_m)
        }
    }
}

/// Turns frames into frame tokens and a scene memory into scene tokens.
#[derive(Clone)]
pub struct Tokenizer3d {
    voxelizer: Voxelizer,
    recipe: TokenRecipe,
    table: SemanticTable,
    /// Table rows that are room structure, not objects.
    structure: Vec<u16>,
}

/// The 3D tokenizer over the bundled semantic table (`data/semantic`).
pub fn bundled(recipe: TokenRecipe) -> Result<Tokenizer3d> {
    let path = envs::bundled::SEMANTIC.require()?;
    Tokenizer3d::new(SemanticTable::load(&path)?, recipe)
}

impl Tokenizer3d {
    pub fn new(table: SemanticTable, recipe: TokenRecipe) -> Result<Tokenizer3d> {
        let structure = ["Floor", "Wall"]
            .iter()
            .filter_map(|c| table.index_of(c).map(|i| i as u16))
            .collect();
        Ok(Tokenizer3d {
            voxelizer: Voxelizer::new(recipe.resolution_m)?,
            recipe,
            table,
            structure,
        })
    }

    pub fn recipe(&self) -> TokenRecipe {
        self.recipe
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
        SceneMemory::new(self.recipe.resolution_m)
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

    /// Object voxels, at most `MAX_TOKENS` (see the module note for the order they are chosen
    /// in), written in key order.
    fn features<'a>(&self, voxels: impl Iterator<Item = (VoxelKey, &'a VoxelFeature)>) -> Vec<f32> {
        let kept: Vec<(VoxelKey, &VoxelFeature)> = voxels
            .filter(|(_, f)| !self.structure.contains(&f.dominant_class()))
            .collect();
        let chosen = match self.recipe.choice {
            TokenChoice::ClassesFirst => choose_tokens(&kept, MAX_TOKENS),
            TokenChoice::MostPoints => most_points(&kept, MAX_TOKENS),
        };
        let mut out = Vec::with_capacity(chosen.len() * self.feature_dim());
        for i in chosen {
            kept[i].1.write_vector(&self.table, &mut out);
        }
        out
    }
}

/// Indices of `voxels`, most points first (ties by key).
fn by_points(voxels: &[(VoxelKey, &VoxelFeature)]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..voxels.len()).collect();
    order.sort_by(|&a, &b| {
        voxels[b]
            .1
            .points
            .cmp(&voxels[a].1.points)
            .then(voxels[a].0.cmp(&voxels[b].0))
    });
    order
}

/// Indices of the `cap` voxels with most points (ties by key), in key order.
fn most_points(voxels: &[(VoxelKey, &VoxelFeature)], cap: usize) -> Vec<usize> {
    let mut order = by_points(voxels);
    order.truncate(cap);
    order.sort_unstable_by_key(|&i| voxels[i].0);
    order
}

/// How far below a voxel its support is looked for, in voxels.
const SUPPORT_DEPTH: i32 = 2;

/// Indices into `voxels` (sorted by key, as memories and frames give them) of the tokens to
/// keep, in key order: the largest voxel of each dominant class, then the nearest voxel under
/// each of those (what it rests on), then the rest by point count; ties by key.
pub fn choose_tokens(voxels: &[(VoxelKey, &VoxelFeature)], cap: usize) -> Vec<usize> {
    let by_points = by_points(voxels);
    let mut taken = vec![false; voxels.len()];
    let mut chosen = Vec::with_capacity(cap.min(voxels.len()));
    let mut take = |i: usize, chosen: &mut Vec<usize>| {
        if !taken[i] && chosen.len() < cap {
            taken[i] = true;
            chosen.push(i);
        }
    };
    let mut classes = std::collections::BTreeSet::new();
    let firsts: Vec<usize> = by_points
        .iter()
        .copied()
        .filter(|&i| classes.insert(voxels[i].1.dominant_class()))
        .collect();
    for &i in &firsts {
        take(i, &mut chosen);
    }
    for &i in &firsts {
        let [x, y, z] = voxels[i].0;
        let below = (1..=SUPPORT_DEPTH)
            .find_map(|d| voxels.binary_search_by(|(k, _)| k.cmp(&[x, y - d, z])).ok());
        if let Some(j) = below {
            take(j, &mut chosen);
        }
    }
    for &i in &by_points {
        take(i, &mut chosen);
    }
    chosen.sort_unstable_by_key(|&i| voxels[i].0);
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;

    fn voxel(class: u16, points: u32) -> VoxelFeature {
        VoxelFeature {
            points,
            classes: vec![(class, points)],
            color: [0.0; 3],
            position: [0.0; 3],
        }
    }

    #[test]
    fn small_objects_and_what_they_rest_on_survive_the_cap() {
        // A counter (class 1) of three voxels and an apple (class 2) of 5 points on its middle one.
        let (c0, c1, c2, apple) = (voxel(1, 100), voxel(1, 70), voxel(1, 80), voxel(2, 5));
        let voxels = vec![
            ([0, 0, 0], &c0),
            ([1, 0, 0], &c1),
            ([1, 1, 0], &apple),
            ([2, 0, 0], &c2),
        ];
        // Best-supported first would keep the counter's 100, 80 and 70-point voxels; the apple
        // comes in as its class's only voxel, the 70-point voxel as what it rests on.
        assert_eq!(choose_tokens(&voxels, 3), vec![0, 1, 2]);
        // With room for one more, the rest go by points; at two, the classes come first.
        assert_eq!(choose_tokens(&voxels, 4), vec![0, 1, 2, 3]);
        assert_eq!(choose_tokens(&voxels, 2), vec![0, 2]);
        // The support is looked for two voxels down, no further.
        let high = vec![
            ([1, 0, 0], &c1),
            ([1, 3, 0], &apple),
            ([2, 0, 0], &c2),
            ([3, 0, 0], &c0),
        ];
        assert_eq!(choose_tokens(&high, 3), vec![1, 2, 3]);
        // The coarse recipe's choice keeps the best-supported voxels only.
        assert_eq!(most_points(&voxels, 3), vec![0, 1, 3]);
    }
}
