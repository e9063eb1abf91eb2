//! Scene-LLM's model: the projection of voxel features into the LLM's embedding space, the
//! `[3D]` / `[/3D]` boundary embeddings, and a Llama decoder of our own.
//!
//! Why our own decoder: candle-transformers' llama returns last-position logits only, uses fused
//! ops that silently cut gradients (docs/candle.md §1), and never resets its cache.

pub mod card;
pub mod gguf;
pub mod hf;
mod init;
pub mod llama;
pub mod lora;
pub mod projector;
pub mod scene_llm;

pub use card::ModelCard;
pub use llama::{Cache, Llama, LlamaConfig, Ops};
pub use lora::{AdapterFiles, LoraConfig};
pub use projector::Projector;
pub use scene_llm::SceneLlmModel;

#[cfg(test)]
pub(crate) mod tests;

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
