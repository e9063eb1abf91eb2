//! An adapter PEFT itself wrote, over a base transformers itself wrote, gives PyTorch's logits
//! here, adapted, merged and not; and one written here gives PEFT the logits it gives here.
//! Ignored: it needs a Python with torch, transformers and peft
//! (`PEFT_PYTHON=…/bin/python cargo test --release -p planner --test peft_interop -- --ignored`).

#![allow(clippy::unwrap_used)] // a test: a failed step is a failed test

use std::path::Path;
use std::process::Command;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use planner::model::{hf, AdapterFiles, Llama, LoraConfig, Ops};

fn logits(llama: &Llama, ids: &[u32]) -> Vec<Vec<f32>> {
    let ids = Tensor::new(ids, &Device::Cpu)
        .unwrap()
        .unsqueeze(0)
        .unwrap();
    llama
        .forward_embeds(&llama.embed_ids(&ids).unwrap(), 0, None, Ops::Fused)
        .unwrap()
        .squeeze(0)
        .unwrap()
        .to_vec2()
        .unwrap()
}

fn max_diff(ours: &[Vec<f32>], theirs: &serde_json::Value) -> f32 {
    let theirs: Vec<Vec<f32>> = serde_json::from_value(theirs.clone()).unwrap();
    assert_eq!(ours.len(), theirs.len());
    ours.iter()
        .flatten()
        .zip(theirs.iter().flatten())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max)
}

#[test]
#[ignore = "needs PEFT_PYTHON: a Python with torch, transformers and peft"]
fn adapters_cross_between_peft_and_here_with_the_same_logits() {
    let python = std::env::var("PEFT_PYTHON").expect("PEFT_PYTHON");
    let python = python.as_str();
    let dir = tempfile::tempdir().unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/peft_fixture.py");
    let status = Command::new(python)
        .arg(script)
        .arg(dir.path())
        .status()
        .unwrap();
    assert!(status.success());
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("expected.json")).unwrap())
            .unwrap();
    let ids: Vec<u32> = serde_json::from_value(expected["ids"].clone()).unwrap();
    let mut model = hf::load(&dir.path().join("base"), DType::F32, &Device::Cpu).unwrap();
    let base = max_diff(&logits(&model.llama, &ids), &expected["base"]);
    assert!(base < 1e-4, "base max |Δlogit| {base}");

    let files = AdapterFiles::new(&dir.path().join("adapter"));
    let cfg = files.config().unwrap();
    assert_eq!((cfg.rank, cfg.alpha), (4, 8.0));
    let weights = files.weights(DType::F32, &Device::Cpu).unwrap();
    model
        .llama
        .attach_lora(&cfg, &weights, &files.weights_file())
        .unwrap();
    assert_eq!(model.llama.adapted(), 2 * 3);
    let adapted = max_diff(&logits(&model.llama, &ids), &expected["lora"]);
    let moved = max_diff(&logits(&model.llama, &ids), &expected["base"]);
    println!("adapted max |Δlogit| {adapted} (the adapter moves them by {moved})");
    assert!(adapted < 1e-4 && moved > 1e-2, "{adapted} {moved}");
    model.llama.merge_lora().unwrap();
    let merged = max_diff(&logits(&model.llama, &ids), &expected["lora"]);
    assert!(merged < 1e-4, "merged max |Δlogit| {merged}");

    // The other way: an adapter of our own (B made non-zero) written in PEFT's layout.
    let mut ours = hf::load(&dir.path().join("base"), DType::F32, &Device::Cpu).unwrap();
    let cfg = LoraConfig {
        rank: 2,
        alpha: 6.0,
        targets: vec!["k_proj".into(), "o_proj".into(), "gate_proj".into()],
        rslora: false,
    };
    let vars = VarMap::new();
    let vb = VarBuilder::from_varmap(&vars, DType::F32, &Device::Cpu);
    ours.llama
        .attach_lora(&cfg, &vb, Path::new("<test>"))
        .unwrap();
    for (name, v) in vars.data().lock().unwrap().iter() {
        if name.contains("lora_B") {
            v.set(&(v.as_tensor().ones_like().unwrap() * 0.05).unwrap())
                .unwrap();
        }
    }
    let adapter = dir.path().join("ours");
    AdapterFiles::new(&adapter)
        .write(&cfg, Some("tiny-llama"), &vars)
        .unwrap();
    let out = dir.path().join("peft-ran-ours.json");
    let status = Command::new(python)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/peft_fixture.py"))
        .arg("--load")
        .arg(dir.path().join("base"))
        .arg(&adapter)
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let peft: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let theirs = max_diff(&logits(&ours.llama, &ids), &peft["lora"]);
    let moved = max_diff(&logits(&ours.llama, &ids), &expected["base"]);
    println!("PEFT on our adapter: max |Δlogit| {theirs} (the adapter moves them by {moved})");
    assert!(theirs < 1e-4 && moved > 1e-2, "{theirs} {moved}");
}
