//! Scene-LLM's hybrid point-voxel representation: a frame's points tokenised by a fixed
//! voxel grid, one feature per voxel from its largest point cluster, and the scene memory
//! updated with the visibility mask, F(t+1) = F(t)·(1 − V̂) + F̂·V̂.
//!
//! Clustering inside a voxel is a nearest-neighbour rule on the image lattice: each point is
//! linked to its right and lower pixel neighbours when both fall into the same voxel and lie
//! within `link_m` in 3D; clusters are the connected components. A voxel that straddles a mug and
//! the table behind it takes the larger cluster's features instead of blending the two. The
//! components are found scanline-style: runs of linked points along a row, then union-find over
//! runs for the links to the row above — linear in the points, with few unions, which is what
//! keeps a 90,000-point update fast.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use crate::error::{PlannerError, Result};
use crate::points::FramePoints;
use crate::semantic::SemanticTable;

/// Integer voxel coordinates: `floor(position / resolution)`.
pub type VoxelKey = [i32; 3];

/// The paper's voxel size.
pub const DEFAULT_RESOLUTION_M: f32 = 0.18;

/// One voxel's feature: the mean of its largest cluster, with the semantic part kept as a
/// class histogram (rows of the semantic table are looked up, never copied per point).
#[derive(Clone, Debug, PartialEq)]
pub struct VoxelFeature {
    /// Points in the cluster.
    pub points: u32,
    /// (class, points) sorted by class.
    pub classes: Vec<(u16, u32)>,
    /// Mean colour, 0..1.
    pub color: [f32; 3],
    /// Mean world position, metres.
    pub position: [f32; 3],
}

impl VoxelFeature {
    /// Append the voxel's feature vector: semantic (D, the histogram-weighted mean of table rows),
    /// colour (3), position (3) — the paper's 1030 = 1024 + 3 + 3 with D = `table.dim`.
    pub fn write_vector(&self, table: &SemanticTable, out: &mut Vec<f32>) {
        let start = out.len();
        out.resize(start + table.dim, 0.0);
        let total = self.points.max(1) as f32;
        for &(class, count) in &self.classes {
            let w = count as f32 / total;
            for (o, v) in out[start..].iter_mut().zip(table.row(usize::from(class))) {
                *o += w * v;
            }
        }
        out.extend_from_slice(&self.color);
        out.extend_from_slice(&self.position);
    }

    /// The class with the most points.
    pub fn dominant_class(&self) -> u16 {
        self.classes
            .iter()
            .max_by_key(|&&(c, n)| (n, std::cmp::Reverse(c)))
            .map_or(0, |&(c, _)| c)
    }
}

/// The voxels a frame sees, sorted by key: the keys are the visibility map V̂, the features F̂.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameVoxels {
    pub resolution_m: f32,
    pub keys: Vec<VoxelKey>,
    pub features: Vec<VoxelFeature>,
}

/// Tokenises frames; keeps its buffers between frames.
#[derive(Clone, Debug)]
pub struct Voxelizer {
    resolution_m: f32,
    link_m: f32,
    runs: Vec<Run>,
    run_of_point: Vec<u32>,
    point_of_pixel: Vec<u32>,
    /// Union-find over runs.
    parent: Vec<u32>,
    size: Vec<u32>,
}

const NONE: u32 = u32::MAX;

impl Voxelizer {
    /// A voxelizer at `resolution_m`, linking points closer than a third of a voxel.
    pub fn new(resolution_m: f32) -> Result<Voxelizer> {
        if !(resolution_m.is_finite() && resolution_m > 0.0) {
            return Err(PlannerError::Resolution(resolution_m));
        }
        Ok(Voxelizer {
            resolution_m,
            link_m: resolution_m / 3.0,
            runs: Vec::new(),
            run_of_point: Vec::new(),
            point_of_pixel: Vec::new(),
            parent: Vec::new(),
            size: Vec::new(),
        })
    }

    pub fn resolution_m(&self) -> f32 {
        self.resolution_m
    }

    /// Points must come in increasing pixel order (as [`FramePoints::from_observation`] makes
    /// them).
    pub fn voxelize(&mut self, points: &FramePoints) -> FrameVoxels {
        let link2 = self.link_m * self.link_m;
        let keys = self.find_runs(points, link2);
        self.link_rows(points, link2);
        let best = self.largest_clusters(keys.len());
        let sums = self.cluster_sums(points, &best);
        sums.into_frame(self.resolution_m, &keys, &best)
    }

    /// Step 1, the runs: maximal stretches of a row whose consecutive points share a voxel and
    /// are linked. A run lies in one voxel; its points are contiguous. Fills `runs` and
    /// `run_of_point`; returns the voxels' keys in the order their first run came (a run's
    /// `slot` indexes them).
    fn find_runs(&mut self, points: &FramePoints, link2: f32) -> Vec<VoxelKey> {
        let n = points.len();
        let w = points.width.max(1);
        let inv = 1.0 / self.resolution_m;
        let mut slots: FastMap<VoxelKey, u32> = FastMap::default();
        let mut keys: Vec<VoxelKey> = Vec::new();
        self.runs.clear();
        self.run_of_point.clear();
        let mut prev_key = [i32::MIN; 3];
        for i in 0..n {
            let p = &points.world[i];
            let key = p.map(|c| floor_i32(c * inv));
            let px = points.pixel[i];
            let continues = i > 0
                && key == prev_key
                && px == points.pixel[i - 1] + 1
                && !(px as usize).is_multiple_of(w)
                && close(p, &points.world[i - 1], link2);
            if continues {
                if let Some(run) = self.runs.last_mut() {
                    run.end += 1;
                }
            } else {
                let slot = *slots.entry(key).or_insert_with(|| {
                    keys.push(key);
                    keys.len() as u32 - 1
                });
                self.runs.push(Run {
                    start: i as u32,
                    end: i as u32 + 1,
                    slot,
                });
            }
            prev_key = key;
            self.run_of_point.push(self.runs.len() as u32 - 1);
        }
        keys
    }

    /// Step 2: links runs to the row above (the down-neighbour links), by union-find over runs
    /// (`parent`, `size`).
    fn link_rows(&mut self, points: &FramePoints, link2: f32) {
        let w = points.width.max(1);
        self.point_of_pixel.clear();
        self.point_of_pixel.resize(w * points.height, NONE);
        for (i, &px) in points.pixel.iter().enumerate() {
            if let Some(slot) = self.point_of_pixel.get_mut(px as usize) {
                *slot = i as u32;
            }
        }
        self.parent.clear();
        self.parent.extend(0..self.runs.len() as u32);
        self.size.clear();
        self.size.extend(self.runs.iter().map(|r| r.end - r.start));
        let mut last_pair = (NONE, NONE);
        for i in 0..points.len() {
            let px = points.pixel[i] as usize;
            let Some(&j) = px
                .checked_sub(w)
                .and_then(|above| self.point_of_pixel.get(above))
            else {
                continue;
            };
            if j == NONE {
                continue;
            }
            let pair = (self.run_of_point[i], self.run_of_point[j as usize]);
            if pair == last_pair {
                continue;
            }
            let (ra, rb) = (&self.runs[pair.0 as usize], &self.runs[pair.1 as usize]);
            if ra.slot == rb.slot && close(&points.world[i], &points.world[j as usize], link2) {
                union(&mut self.parent, &mut self.size, pair.0, pair.1);
                last_pair = pair;
            }
        }
    }

    /// Step 3: the largest cluster of each of `voxels` voxels as (size, first point, root run);
    /// ties go to the cluster with the earliest point. Leaves every run's `parent` its root.
    fn largest_clusters(&mut self, voxels: usize) -> Vec<(u32, u32, u32)> {
        let runs = self.runs.len();
        let mut best: Vec<(u32, u32, u32)> = vec![(0, NONE, NONE); voxels];
        let mut first_of_root: Vec<u32> = vec![NONE; runs];
        for r in 0..runs {
            let root = find(&mut self.parent, r as u32) as usize;
            self.parent[r] = root as u32;
            first_of_root[root] = first_of_root[root].min(self.runs[r].start);
        }
        for (r, &first) in first_of_root.iter().enumerate() {
            let root = self.parent[r];
            if root != r as u32 {
                continue;
            }
            let s = self.runs[r].slot as usize;
            let size = self.size[r];
            if size > best[s].0 || (size == best[s].0 && first < best[s].1) {
                best[s] = (size, first, root);
            }
        }
        best
    }

    /// Step 4: sums the colour and position of each voxel's largest cluster (`best`, from
    /// [`Voxelizer::largest_clusters`]) and histograms its classes.
    fn cluster_sums(&self, points: &FramePoints, best: &[(u32, u32, u32)]) -> ClusterSums {
        let mut rgb: Vec<[u32; 3]> = vec![[0; 3]; best.len()];
        let mut xyz: Vec<[f32; 3]> = vec![[0.0; 3]; best.len()];
        let mut classes: Vec<Vec<(u16, u32)>> = vec![Vec::new(); best.len()];
        for (r, run) in self.runs.iter().enumerate() {
            let s = run.slot as usize;
            if self.parent[r] != best[s].2 {
                continue;
            }
            for i in run.start as usize..run.end as usize {
                let (c, p) = (points.color[i], points.world[i]);
                for k in 0..3 {
                    rgb[s][k] += u32::from(c[k]);
                    xyz[s][k] += p[k];
                }
                let class = points.class[i];
                match classes[s].iter_mut().find(|(k, _)| *k == class) {
                    Some((_, count)) => *count += 1,
                    None => classes[s].push((class, 1)),
                }
            }
        }
        ClusterSums { rgb, xyz, classes }
    }
}

/// Whether two points lie within the link distance (`link2`: its square).
#[inline]
fn close(a: &[f32; 3], b: &[f32; 3], link2: f32) -> bool {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2) <= link2
}

/// Per voxel (by slot), its largest cluster's colour and position sums and class histogram.
struct ClusterSums {
    rgb: Vec<[u32; 3]>,
    xyz: Vec<[f32; 3]>,
    classes: Vec<Vec<(u16, u32)>>,
}

impl ClusterSums {
    /// The frame's voxels sorted by key, each the mean of its largest cluster (`best[slot].0`
    /// points) with its classes sorted.
    fn into_frame(
        mut self,
        resolution_m: f32,
        keys: &[VoxelKey],
        best: &[(u32, u32, u32)],
    ) -> FrameVoxels {
        let mut order: Vec<usize> = (0..keys.len()).collect();
        order.sort_unstable_by_key(|&s| keys[s]);
        let mut out = FrameVoxels {
            resolution_m,
            keys: Vec::with_capacity(keys.len()),
            features: Vec::with_capacity(keys.len()),
        };
        for s in order {
            let mut classes = std::mem::take(&mut self.classes[s]);
            let count = best[s].0 as f32;
            classes.sort_unstable();
            out.keys.push(keys[s]);
            out.features.push(VoxelFeature {
                points: best[s].0,
                classes,
                color: self.rgb[s].map(|c| c as f32 / 255.0 / count),
                position: self.xyz[s].map(|p| p / count),
            });
        }
        out
    }
}

/// A stretch of one image row inside one voxel: points `start..end`.
#[derive(Clone, Copy, Debug)]
struct Run {
    start: u32,
    end: u32,
    slot: u32,
}

/// `floor` as an integer without the libm call that x86-64's baseline (no SSE4.1) makes.
#[inline]
fn floor_i32(x: f32) -> i32 {
    let t = x as i32;
    if (t as f32) > x {
        t - 1
    } else {
        t
    }
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let up = parent[parent[i as usize] as usize];
        parent[i as usize] = up;
        i = up;
    }
    i
}

fn union(parent: &mut [u32], size: &mut [u32], a: u32, b: u32) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra == rb {
        return;
    }
    let (big, small) = if size[ra as usize] >= size[rb as usize] {
        (ra, rb)
    } else {
        (rb, ra)
    };
    parent[small as usize] = big;
    size[big as usize] += size[small as usize];
}

/// The scene memory: one feature per voxel ever seen. Its size follows the occupied voxels,
/// not the room's bounding box.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneMemory {
    resolution_m: f32,
    voxels: FastMap<VoxelKey, VoxelFeature>,
}

impl SceneMemory {
    pub fn new(resolution_m: f32) -> Result<SceneMemory> {
        Voxelizer::new(resolution_m)?;
        Ok(SceneMemory {
            resolution_m,
            voxels: FastMap::default(),
        })
    }

    /// F(t+1) = F(t)·(1 − V̂) + F̂·V̂ with a binary V̂: voxels the frame sees take the frame's
    /// features, every other voxel keeps its own.
    pub fn update(&mut self, frame: &FrameVoxels) -> Result<()> {
        if frame.resolution_m != self.resolution_m {
            return Err(PlannerError::Resolution(frame.resolution_m));
        }
        for (key, feature) in frame.keys.iter().zip(&frame.features) {
            self.voxels.insert(*key, feature.clone());
        }
        Ok(())
    }

    pub fn resolution_m(&self) -> f32 {
        self.resolution_m
    }

    pub fn len(&self) -> usize {
        self.voxels.len()
    }

    pub fn is_empty(&self) -> bool {
        self.voxels.is_empty()
    }

    pub fn get(&self, key: &VoxelKey) -> Option<&VoxelFeature> {
        self.voxels.get(key)
    }

    /// Every voxel as a token, in a stable order (by key: x, then y, then z).
    pub fn tokens(&self) -> Vec<(VoxelKey, &VoxelFeature)> {
        let mut tokens: Vec<_> = self.voxels.iter().map(|(k, f)| (*k, f)).collect();
        tokens.sort_unstable_by_key(|(k, _)| *k);
        tokens
    }
}

/// A multiply-xor hasher for small integer keys (std's SipHash is several times slower here).
#[derive(Default, Clone, Copy)]
pub struct KeyHasher(u64);

impl Hasher for KeyHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }
    fn write_i32(&mut self, v: i32) {
        self.write_u64(v as u32 as u64);
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
    fn write_usize(&mut self, v: usize) {
        self.write_u64(v as u64);
    }
}

pub type FastMap<K, V> = HashMap<K, V, BuildHasherDefault<KeyHasher>>;

#[cfg(test)]
mod tests {
    use super::*;

    /// Points on a `w`-wide pixel grid; each is (world, class, colour).
    fn frame(width: usize, height: usize, pts: &[(usize, [f32; 3], u16, [u8; 3])]) -> FramePoints {
        FramePoints {
            width,
            height,
            world: pts.iter().map(|p| p.1).collect(),
            class: pts.iter().map(|p| p.2).collect(),
            color: pts.iter().map(|p| p.3).collect(),
            pixel: pts.iter().map(|p| p.0 as u32).collect(),
            skipped: 0,
        }
    }

    #[test]
    fn resolution_must_be_positive() {
        assert!(Voxelizer::new(0.0).is_err());
        assert!(Voxelizer::new(-0.1).is_err());
        assert!(Voxelizer::new(f32::NAN).is_err());
        assert!(SceneMemory::new(0.0).is_err());
    }

    #[test]
    fn the_largest_cluster_is_averaged() {
        // One 0.18 m voxel [0, 0.18)³ seen on a 4×2 image. Pixels 0–2 (row 0) and 4–5 (row 1)
        // are a table surface near z = 0.05 (class 1, grey); pixels 3 and 7 are a mug 0.1 m
        // in front (class 2, red): linked to each other, not to the table (0.06 m link).
        let table = |px, x: f32, y: f32| (px, [x, y, 0.05], 1u16, [100u8, 100, 100]);
        let mug = |px, y: f32| (px, [0.16, y, 0.15], 2u16, [200u8, 0, 0]);
        let pts = [
            table(0, 0.01, 0.01),
            table(1, 0.03, 0.01),
            table(2, 0.05, 0.01),
            mug(3, 0.01),
            table(4, 0.01, 0.03),
            table(5, 0.03, 0.03),
            mug(7, 0.03),
        ];
        let mut v = Voxelizer::new(0.18).unwrap();
        let out = v.voxelize(&frame(4, 2, &pts));
        assert_eq!(out.keys, vec![[0, 0, 0]]);
        let f = &out.features[0];
        // Hand-computed mean of the 5 table points.
        assert_eq!(f.points, 5);
        assert_eq!(f.classes, vec![(1, 5)]);
        let mean = |v: [f32; 5]| v.iter().sum::<f32>() / 5.0;
        assert!((f.position[0] - mean([0.01, 0.03, 0.05, 0.01, 0.03])).abs() < 1e-6);
        assert!((f.position[1] - mean([0.01, 0.01, 0.01, 0.03, 0.03])).abs() < 1e-6);
        assert!((f.position[2] - 0.05).abs() < 1e-6);
        assert!((f.color[0] - 100.0 / 255.0).abs() < 1e-6);
        // With a semantic table the vector is row 1, then colour, then position.
        let t = SemanticTable::new(
            "t",
            2,
            vec!["A".into(), "B".into(), "C".into()],
            vec![0., 0., 1., 2., 3., 4.],
        )
        .unwrap();
        let mut vec = Vec::new();
        f.write_vector(&t, &mut vec);
        assert_eq!(vec.len(), 2 + 3 + 3);
        assert_eq!(&vec[..2], &[1.0, 2.0]);
    }

    #[test]
    fn points_split_across_voxels_and_keys_are_sorted() {
        let p = |px, x: f32| (px, [x, 0.01, 0.01], 0u16, [0u8, 0, 0]);
        // x = 0.2 lies in voxel 1, x = −0.01 in voxel −1.
        let pts = [p(0, 0.2), p(1, 0.01), p(2, -0.01)];
        let out = Voxelizer::new(0.18).unwrap().voxelize(&frame(3, 1, &pts));
        assert_eq!(out.keys, vec![[-1, 0, 0], [0, 0, 0], [1, 0, 0]]);
        assert!(out.features.iter().all(|f| f.points == 1));
    }

    #[test]
    fn update_replaces_seen_voxels_and_keeps_the_rest_bit_for_bit() {
        let feature = |x: f32, class| VoxelFeature {
            points: 3,
            classes: vec![(class, 3)],
            color: [0.1, 0.2, 0.3],
            position: [x, 1.0 / 3.0, 2.0 / 7.0],
        };
        let mut memory = SceneMemory::new(0.18).unwrap();
        let first = FrameVoxels {
            resolution_m: 0.18,
            keys: vec![[0, 0, 0], [1, 0, 0], [2, 0, 0]],
            features: vec![feature(0.1, 1), feature(0.2, 1), feature(0.3, 1)],
        };
        memory.update(&first).unwrap();
        let before = memory.clone();
        // The second frame sees voxels 1 and 3 only (V̂ = {1, 3}).
        let second = FrameVoxels {
            resolution_m: 0.18,
            keys: vec![[1, 0, 0], [3, 0, 0]],
            features: vec![feature(0.25, 2), feature(0.6, 2)],
        };
        memory.update(&second).unwrap();
        for k in [[0, 0, 0], [2, 0, 0]] {
            let (a, b) = (memory.get(&k).unwrap(), before.get(&k).unwrap());
            assert_eq!(a.position.map(f32::to_bits), b.position.map(f32::to_bits));
            assert_eq!(a, b);
        }
        assert_eq!(memory.get(&[1, 0, 0]), Some(&feature(0.25, 2)));
        assert_eq!(memory.get(&[3, 0, 0]), Some(&feature(0.6, 2)));
        assert_eq!(memory.len(), 4);
        let keys: Vec<VoxelKey> = memory.tokens().iter().map(|t| t.0).collect();
        assert_eq!(keys, vec![[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]);
        let wrong = FrameVoxels {
            resolution_m: 0.25,
            ..FrameVoxels::default()
        };
        assert!(memory.update(&wrong).is_err());
    }
}
