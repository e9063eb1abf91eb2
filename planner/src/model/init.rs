//! Initial weights that a seed reproduces (candle's CPU generator cannot be seeded).

use candle_core::Tensor;
use candle_nn::VarMap;

use crate::error::Result;

/// SplitMix64, for initial weights that a seed reproduces.
struct SplitMix(u64);

impl SplitMix {
    /// Uniform in (0, 1).
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 + 1e-12
    }

    /// Normal(0, std) by Box–Muller.
    fn normal(&mut self, std: f64) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos() * std
    }
}

/// Set each of `map`'s variables, in name order, to the values `draw` gives (name, count).
fn fill(map: &VarMap, mut draw: impl FnMut(&str, &[usize]) -> Option<Vec<f32>>) -> Result<()> {
    let data = envs::sync::lock(map.data());
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let v = &data[name];
        if let Some(values) = draw(name, v.as_tensor().dims()) {
            v.set(&Tensor::from_vec(
                values,
                v.as_tensor().shape(),
                v.as_tensor().device(),
            )?)?;
        }
    }
    Ok(())
}

/// Overwrite every parameter from a seeded normal(0, std) (norm weights, named `*norm*`, get 1).
pub(crate) fn seeded_init(map: &VarMap, seed: u64, std: f64) -> Result<()> {
    let mut rng = SplitMix(seed);
    fill(map, |name, dims| {
        let n = dims.iter().product();
        Some(if name.contains("norm") {
            vec![1.0; n]
        } else if name.ends_with("bias") {
            vec![0.0; n]
        } else {
            (0..n).map(|_| rng.normal(std) as f32).collect()
        })
    })
}

/// PEFT's LoRA initialisation from a seed: A Kaiming-uniform in ±1/√fan_in, B left at zero.
pub(crate) fn seeded_lora_init(map: &VarMap, seed: u64) -> Result<()> {
    let mut rng = SplitMix(seed);
    fill(map, |name, dims| {
        let (&[rank, fan_in], true) = (dims, name.contains(".lora_A.")) else {
            return None;
        };
        let bound = 1.0 / (fan_in as f64).sqrt();
        Some(
            (0..rank * fan_in)
                .map(|_| ((2.0 * rng.uniform() - 1.0) * bound) as f32)
                .collect(),
        )
    })
}
