//! Scene-LLM's model: the projection of voxel features into the LLM's embedding space, the
//! `[3D]` / `[/3D]` boundary embeddings, and a Llama decoder of our own.
//!
//! Why our own decoder: candle-transformers' llama returns last-position logits only, uses fused
//! ops that silently cut gradients (docs/candle.md §1), and never resets its cache.

pub mod card;
pub mod gguf;
pub mod hf;
mod init;
pub mod kernels;
pub mod llama;
pub mod lora;
pub mod projector;
pub mod q4;
pub mod q8;
pub mod rows;
pub mod scene_llm;
pub mod word_init;

pub use card::ModelCard;
pub use llama::{Cache, Llama, LlamaConfig, Ops};
pub use lora::{AdapterFiles, LoraConfig};
pub use projector::Projector;
pub use rows::{RowCache, RowDecoder, RowFormat};
pub use scene_llm::SceneLlmModel;

#[cfg(test)]
pub(crate) mod tests;

/// Candle asks for the number of physical cores at every matmul and, on Linux, reads
/// `/proc/cpuinfo` to answer unless `RAYON_NUM_THREADS` holds it: a fifth of a one-worker
/// evaluation's time went to that (BENCHMARKS.md, "Evaluation at the controller's pace"). Call
/// once at the start of `main`, before any other thread: rayon's global pool is built at its own
/// default first, then the variable is set to candle's own answer, so neither the pool nor any
/// matmul's parallelism changes. A variable the user set is left as it is
/// ([`thread_count_is_users`]).
pub fn pin_thread_count() {
    let users = std::env::var_os("RAYON_NUM_THREADS").is_some();
    // A second call finds the first's answer, which is the one to keep.
    let _ = USERS_THREAD_COUNT.set(users);
    if users {
        return;
    }
    // Already built (a second call): its size stands either way.
    let _ = rayon::ThreadPoolBuilder::new().build_global();
    std::env::set_var(
        "RAYON_NUM_THREADS",
        candle_core::utils::get_num_threads().to_string(),
    );
}

static USERS_THREAD_COUNT: std::sync::OnceLock<bool> = std::sync::OnceLock::new();

/// Whether `RAYON_NUM_THREADS` is the user's: set before [`pin_thread_count`], or set at all
/// where it was never called. A command that chooses its own count (`eval`'s workers each on
/// one thread) overrides a pinned value, never the user's.
pub fn thread_count_is_users() -> bool {
    USERS_THREAD_COUNT
        .get()
        .copied()
        .unwrap_or_else(|| std::env::var_os("RAYON_NUM_THREADS").is_some())
}

/// The device models run on: the first CUDA GPU with the `cuda` feature, else the CPU.
pub fn device() -> crate::Result<candle_core::Device> {
    #[cfg(feature = "cuda")]
    {
        Ok(candle_core::Device::new_cuda(0)?)
    }
    #[cfg(not(feature = "cuda"))]
    {
        Ok(candle_core::Device::Cpu)
    }
}
