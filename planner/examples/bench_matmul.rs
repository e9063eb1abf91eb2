//! SmolLM2-135M's gate and up projections (576 → 2 × 1536) of all 30 layers, one after another
//! as a pass reads them (90 MB of f32, so the weights come from memory, not the caches), for
//! passes of 1 to 256 rows: candle's f32 gemm against the q8_0 and Q4_1 row kernels. Where the
//! kernels stop being faster decides how long a pass may be and still run on quantised rows
//! (`rows::Q8_PASS_ROWS`).
//!
//!     cargo run --release -p planner --example bench_matmul

use std::time::Instant;

use candle_core::{Device, Tensor};
use planner::model::q4::Q4Rows;
use planner::model::q8::Q8Rows;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time(runs: usize, mut f: impl FnMut()) -> f64 {
    f();
    median(
        (0..runs)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    planner::model::pin_thread_count();
    let (n, k, layers) = (3072, 576, 30); // gate and up stacked
    let mut ws = Vec::new();
    let (mut q8, mut q4) = (Vec::new(), Vec::new());
    for _ in 0..layers {
        let w = Tensor::randn(0f32, 0.05, (n, k), &Device::Cpu)?;
        let rows: Vec<f32> = w.flatten_all()?.to_vec1()?;
        q8.push(Q8Rows::new(&rows, k));
        q4.push(Q4Rows::new(&rows, k));
        ws.push(w.t()?);
    }
    println!(
        "gate+up ({n} × {k}) of {layers} layers, ms a layer, median of 9, {} threads",
        rayon::current_num_threads()
    );
    println!("| rows | f32 gemm (candle) | q8_0 rows | Q4_1 rows |");
    println!("|---|---|---|---|");
    for m in [1usize, 4, 8, 16, 32, 64, 128, 256] {
        let x = Tensor::randn(0f32, 1.0, (m, k), &Device::Cpu)?;
        let xs: Vec<f32> = x.flatten_all()?.to_vec1()?;
        let mut out = vec![0.0; m * n];
        let gemm = time(9, || {
            for wt in &ws {
                let _ = x.matmul(wt).and_then(|y| y.flatten_all()?.to_vec1::<f32>());
            }
        });
        let t8 = time(9, || q8.iter().for_each(|q| q.matmul(&xs, &mut out)));
        let t4 = time(9, || q4.iter().for_each(|q| q.matmul(&xs, &mut out)));
        let per = |t: f64| t * 1e3 / layers as f64;
        println!(
            "| {m} | {:.3} ms | {:.3} ms | {:.3} ms |",
            per(gemm),
            per(t8),
            per(t4)
        );
    }
    Ok(())
}
