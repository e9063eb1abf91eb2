//! The decoder's contracts: gradients reach the projection (finite differences), the LLM is
//! differentiable end to end, and cached generation equals full recomputation.

use candle_core::{DType, Device, IndexOp, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};

use super::{Cache, Llama, LlamaConfig, Ops, Projector};

fn config() -> LlamaConfig {
    LlamaConfig {
        vocab_size: 50,
        hidden_size: 32,
        intermediate_size: 64,
        num_layers: 2,
        num_heads: 4,
        num_kv_heads: 2,
        rope_theta: 10_000.0,
        rms_norm_eps: 1e-5,
        max_position: 64,
        tie_embeddings: true,
        rope_interleaved: false,
    }
}

struct Setup {
    varmap: VarMap,
    llama: Llama,
    projector: Projector,
    features: Tensor,
}

fn setup(dtype: DType) -> Setup {
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, dtype, &dev);
    let llama = Llama::load(vb.pp("llm"), &config()).unwrap();
    let projector = Projector::new(vb.pp("proj"), 10, 32).unwrap();
    let features = Tensor::randn(0.0, 1.0, (5, 10), &dev)
        .unwrap()
        .to_dtype(dtype)
        .unwrap();
    Setup {
        varmap,
        llama,
        projector,
        features,
    }
}

const PREFIX: [u32; 3] = [1, 2, 3];
const SUFFIX: [u32; 4] = [4, 5, 6, 7];

/// Next-token cross-entropy over the suffix, with the scene spliced after the prefix.
fn loss(s: &Setup) -> Tensor {
    let dev = Device::Cpu;
    let ids = |v: &[u32]| Tensor::new(v, &dev).unwrap().unsqueeze(0).unwrap();
    let prefix = s
        .llama
        .embed_ids(&ids(&PREFIX))
        .unwrap()
        .squeeze(0)
        .unwrap();
    let suffix = s
        .llama
        .embed_ids(&ids(&SUFFIX))
        .unwrap()
        .squeeze(0)
        .unwrap();
    let scene = s.projector.scene_block(&s.features).unwrap();
    let x = Tensor::cat(&[&prefix, &scene, &suffix], 0)
        .unwrap()
        .unsqueeze(0)
        .unwrap();
    let logits = s
        .llama
        .forward_embeds(&x, 0, None, Ops::Differentiable)
        .unwrap()
        .squeeze(0)
        .unwrap();
    let start = PREFIX.len() + 5 + 2;
    let predicted = logits.narrow(0, start, SUFFIX.len() - 1).unwrap();
    let targets = Tensor::new(&SUFFIX[1..], &dev).unwrap();
    candle_nn::loss::cross_entropy(&predicted, &targets).unwrap()
}

fn var(s: &Setup, name: &str) -> Var {
    s.varmap.data().lock().unwrap()[name].clone()
}

#[test]
fn finite_differences_confirm_the_projection_gradient() {
    let s = setup(DType::F64);
    let grads = loss(&s).backward().unwrap();
    for name in ["proj.fc1.weight", "proj.fc2.bias", "proj.open_3d"] {
        check_gradient(&s, &grads, &var(&s, name), name);
    }
}

/// The analytic gradient of `v`'s first entry against a central difference of the loss.
fn check_gradient(s: &Setup, grads: &candle_core::backprop::GradStore, v: &Var, name: &str) {
    let analytic: f64 = grads
        .get(v)
        .unwrap_or_else(|| panic!("{name}: no gradient"))
        .flatten_all()
        .unwrap()
        .i(0)
        .unwrap()
        .to_scalar()
        .unwrap();
    let original = v.as_tensor().copy().unwrap();
    let mut bump = vec![0.0f64; original.elem_count()];
    let eps = 1e-5;
    bump[0] = eps;
    let bump = Tensor::from_vec(bump, original.shape(), &Device::Cpu).unwrap();
    v.set(&(&original + &bump).unwrap()).unwrap();
    let up: f64 = loss(s).to_scalar().unwrap();
    v.set(&(&original - &bump).unwrap()).unwrap();
    let down: f64 = loss(s).to_scalar().unwrap();
    v.set(&original).unwrap();
    let numeric = (up - down) / (2.0 * eps);
    assert!(
        (analytic - numeric).abs() <= 1e-6 + 1e-4 * numeric.abs(),
        "{name}: analytic {analytic} vs numeric {numeric}"
    );
    assert!(analytic.abs() > 1e-9, "{name}: the gradient vanished");
}

#[test]
fn every_llm_weight_receives_a_gradient() {
    let s = setup(DType::F32);
    let grads = loss(&s).backward().unwrap();
    let data = s.varmap.data().lock().unwrap();
    let mut missing: Vec<&String> = data
        .iter()
        .filter(|(_, v)| grads.get(v).is_none())
        .map(|(k, _)| k)
        .collect();
    missing.sort();
    assert!(missing.is_empty(), "no gradient for {missing:?}");
    assert_eq!(
        data.len(),
        1 + 2 * 9 + 1 + 4 + 2,
        "embedding, 2 blocks × 9, norm, projector 4 + 2"
    );
}

#[test]
fn cached_generation_equals_full_recomputation() {
    let s = setup(DType::F32);
    let dev = Device::Cpu;
    let ids = Tensor::new(&[1u32, 9, 4, 17, 3, 8, 2], &dev)
        .unwrap()
        .unsqueeze(0)
        .unwrap();
    let x = s.llama.embed_ids(&ids).unwrap();
    for ops in [Ops::Fused, Ops::Differentiable] {
        let full = s.llama.forward_embeds(&x, 0, None, ops).unwrap();
        let mut cache = Cache::default();
        let head = s
            .llama
            .forward_embeds(&x.narrow(1, 0, 4).unwrap(), 0, Some(&mut cache), ops)
            .unwrap();
        assert_eq!(cache.len(), 4);
        let mut last = head;
        for pos in 4..7 {
            last = s
                .llama
                .forward_embeds(&x.narrow(1, pos, 1).unwrap(), pos, Some(&mut cache), ops)
                .unwrap();
        }
        assert_eq!(cache.len(), 7);
        let a: Vec<f32> = full.i((0, 6)).unwrap().to_vec1().unwrap();
        let b: Vec<f32> = last.i((0, 0)).unwrap().to_vec1().unwrap();
        let diff = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max);
        assert!(diff < 1e-4, "{ops:?}: max |Δlogit| {diff}");
        // Restarting at position 0 replaces the cache.
        s.llama
            .forward_embeds(&x.narrow(1, 0, 2).unwrap(), 0, Some(&mut cache), ops)
            .unwrap();
        assert_eq!(cache.len(), 2);
    }
    // The fused and differentiable paths agree.
    let f = s.llama.forward_embeds(&x, 0, None, Ops::Fused).unwrap();
    let d = s
        .llama
        .forward_embeds(&x, 0, None, Ops::Differentiable)
        .unwrap();
    let diff: f32 = (f - d)
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar()
        .unwrap();
    assert!(diff < 1e-4, "fused vs differentiable: {diff}");
}

#[test]
fn a_prompt_longer_than_the_context_is_an_error() {
    let s = setup(DType::F32);
    let x = Tensor::zeros((1, 65, 32), DType::F32, &Device::Cpu).unwrap();
    let err = s
        .llama
        .forward_embeds(&x, 0, None, Ops::Fused)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("65 positions exceed the model's context of 64"),
        "{err}"
    );
}

#[test]
fn a_checkpoint_round_trip_gives_identical_logits() {
    let s = setup(DType::F32);
    let dir = std::env::temp_dir().join(format!("ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.safetensors");
    s.varmap.save(&path).unwrap();
    let dev = Device::Cpu;
    let mut restored = VarMap::new();
    let vb = VarBuilder::from_varmap(&restored, DType::F32, &dev);
    let llama = Llama::load(vb.pp("llm"), &config()).unwrap();
    let projector = Projector::new(vb.pp("proj"), 10, 32).unwrap();
    restored.load(&path).unwrap();
    let ids = Tensor::new(&[3u32, 1, 4, 1, 5], &dev)
        .unwrap()
        .unsqueeze(0)
        .unwrap();
    let logits = |l: &Llama, p: &Projector| {
        let x = Tensor::cat(
            &[
                &l.embed_ids(&ids).unwrap().squeeze(0).unwrap(),
                &p.scene_block(&s.features).unwrap(),
            ],
            0,
        )
        .unwrap()
        .unsqueeze(0)
        .unwrap();
        l.forward_embeds(&x, 0, None, Ops::Fused)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
    };
    assert_eq!(logits(&s.llama, &s.projector), logits(&llama, &projector));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A Hugging Face-layout checkpoint written here: config.json, model.safetensors, tokenizer.json.
pub(crate) fn write_hf_checkpoint(dir: &std::path::Path, layers: usize) -> (Llama, VarMap) {
    std::fs::create_dir_all(dir).unwrap();
    let mut cfg = config();
    cfg.tie_embeddings = false;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let llama = Llama::load(vb, &cfg).unwrap();
    varmap.save(dir.join("model.safetensors")).unwrap();
    let words: Vec<String> = (0..40).map(|i| format!("w{i}")).collect();
    let tok = crate::vocab::word_level_tokenizer(words.iter().map(String::as_str), 1).unwrap();
    tok.save(dir.join("tokenizer.json"), false).unwrap();
    let eos = tok.token_to_id(crate::vocab::EOS).unwrap();
    let config = serde_json::json!({
        "model_type": "llama", "vocab_size": cfg.vocab_size, "hidden_size": cfg.hidden_size,
        "intermediate_size": cfg.intermediate_size, "num_hidden_layers": layers,
        "num_attention_heads": cfg.num_heads, "num_key_value_heads": cfg.num_kv_heads,
        "rope_theta": cfg.rope_theta, "rms_norm_eps": cfg.rms_norm_eps,
        "max_position_embeddings": cfg.max_position, "tie_word_embeddings": false,
        "eos_token_id": eos,
    });
    std::fs::write(dir.join("config.json"), config.to_string()).unwrap();
    (llama, varmap)
}

#[test]
fn a_hugging_face_checkpoint_loads_with_identical_logits() {
    let dir = std::env::temp_dir().join(format!("hf-{}", std::process::id()));
    let (original, _vars) = write_hf_checkpoint(&dir, 2);
    let loaded = super::hf::load(&dir, DType::F32, &Device::Cpu).unwrap();
    assert_eq!(loaded.config.num_layers, 2);
    assert!(!loaded.config.tie_embeddings && !loaded.config.rope_interleaved);
    assert_eq!(
        loaded.tokenizer.id_to_token(loaded.eos).as_deref(),
        Some(crate::vocab::EOS)
    );
    let ids = Tensor::new(&[3u32, 1, 4, 1, 5, 9], &Device::Cpu)
        .unwrap()
        .unsqueeze(0)
        .unwrap();
    let logits = |l: &Llama| {
        l.forward_embeds(&l.embed_ids(&ids).unwrap(), 0, None, Ops::Fused)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
    };
    assert_eq!(logits(&original), logits(&loaded.llama));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_hugging_face_checkpoints_are_named_errors() {
    let base = std::env::temp_dir().join(format!("hf-bad-{}", std::process::id()));
    let err = |dir: &std::path::Path| {
        super::hf::load(dir, DType::F32, &Device::Cpu)
            .err()
            .expect("must fail")
            .to_string()
    };
    // More layers in the config than in the weights.
    let dir = base.join("layers");
    let _ = write_hf_checkpoint(&dir, 3);
    let e = err(&dir);
    assert!(
        e.contains("do not fit config.json") && e.contains("layers"),
        "{e}"
    );
    // Another architecture.
    let dir = base.join("arch");
    let _ = write_hf_checkpoint(&dir, 2);
    let c = std::fs::read_to_string(dir.join("config.json")).unwrap();
    std::fs::write(dir.join("config.json"), c.replace("\"llama\"", "\"gpt2\"")).unwrap();
    let e = err(&dir);
    assert!(e.contains("config.json") && e.contains("gpt2"), "{e}");
    // Truncated weights.
    let dir = base.join("truncated");
    let _ = write_hf_checkpoint(&dir, 2);
    let w = std::fs::read(dir.join("model.safetensors")).unwrap();
    std::fs::write(dir.join("model.safetensors"), &w[..w.len() / 2]).unwrap();
    let e = err(&dir);
    assert!(
        e.contains("model.safetensors") && e.contains("truncated"),
        "{e}"
    );
    // A shard named outside the folder is refused, not opened.
    let dir = base.join("shards");
    let _ = write_hf_checkpoint(&dir, 2);
    std::fs::write(
        dir.join("model.safetensors.index.json"),
        r#"{"weight_map": {"a": "../elsewhere.safetensors"}}"#,
    )
    .unwrap();
    let e = err(&dir);
    assert!(
        e.contains("../elsewhere") && e.contains("not a file name"),
        "{e}"
    );
    // Zero heads: refused by field before anything is allocated (it once divided by zero).
    let dir = base.join("heads");
    let _ = write_hf_checkpoint(&dir, 2);
    let c: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    let mut c = c;
    c["num_attention_heads"] = 0.into();
    std::fs::write(dir.join("config.json"), c.to_string()).unwrap();
    let e = err(&dir);
    assert!(e.contains("config.json") && e.contains("heads"), "{e}");
    std::fs::remove_dir_all(&base).unwrap();
}

// LoRA ------------------------------------------------------------------------------------------

use super::lora::{peft_name, AdapterFiles, LoraConfig};

fn lora_config() -> LoraConfig {
    LoraConfig {
        rank: 2,
        alpha: 4.0,
        targets: ["q_proj", "v_proj", "down_proj"].map(String::from).to_vec(),
        rslora: false,
    }
}

/// Attach a fresh adapter (its own `VarMap`, PEFT's names) to `s.llama`.
fn attach(s: &mut Setup, dtype: DType) -> VarMap {
    let adapter = VarMap::new();
    let vb = VarBuilder::from_varmap(&adapter, dtype, &Device::Cpu);
    s.llama
        .attach_lora(&lora_config(), &vb, std::path::Path::new("<test>"))
        .unwrap();
    adapter
}

/// Give every B a random value (a fresh adapter's are zero, which hides A's gradient).
fn randomise_b(adapter: &VarMap) {
    for (name, v) in adapter.data().lock().unwrap().iter() {
        if name.contains("lora_B") {
            let r = Tensor::randn(0.0, 0.5, v.shape(), &Device::Cpu)
                .unwrap()
                .to_dtype(v.dtype())
                .unwrap();
            v.set(&r).unwrap();
        }
    }
}

fn logits(llama: &Llama) -> Tensor {
    let ids = Tensor::new(&[1u32, 5, 9, 2, 7], &Device::Cpu)
        .unwrap()
        .unsqueeze(0)
        .unwrap();
    let x = llama.embed_ids(&ids).unwrap();
    llama
        .forward_embeds(&x, 0, None, Ops::Differentiable)
        .unwrap()
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_dtype(DType::F64)
        .unwrap()
        .to_scalar()
        .unwrap()
}

#[test]
fn finite_differences_confirm_the_lora_gradients() {
    let mut s = setup(DType::F64);
    let adapter = attach(&mut s, DType::F64);
    assert_eq!(s.llama.adapted(), 2 * 3);
    randomise_b(&adapter);
    let grads = loss(&s).backward().unwrap();
    let vars = adapter.data().lock().unwrap().clone();
    for name in [
        peft_name(0, "q_proj", "lora_A"),
        peft_name(0, "q_proj", "lora_B"),
        peft_name(1, "down_proj", "lora_A"),
        peft_name(1, "v_proj", "lora_B"),
    ] {
        check_gradient(&s, &grads, &vars[&name], &name);
    }
}

#[test]
fn a_fresh_adapter_changes_nothing_and_merging_changes_nothing_more() {
    let mut s = setup(DType::F64);
    let before = logits(&s.llama);
    let adapter = attach(&mut s, DType::F64);
    // PEFT's initialisation: B = 0, so the adapted model is the base model.
    assert_eq!(max_abs_diff(&before, &logits(&s.llama)), 0.0);
    randomise_b(&adapter);
    let unmerged = logits(&s.llama);
    assert!(
        max_abs_diff(&before, &unmerged) > 1e-3,
        "the adapter did nothing"
    );
    s.llama.merge_lora().unwrap();
    assert_eq!(s.llama.adapted(), 0);
    let merged = logits(&s.llama);
    assert!(max_abs_diff(&unmerged, &merged) < 1e-10);
}

#[test]
fn training_the_adapter_leaves_the_base_weights_bit_identical() {
    use candle_nn::Optimizer;
    let mut s = setup(DType::F32);
    let adapter = attach(&mut s, DType::F32);
    let base: Vec<(String, Vec<f32>)> = s
        .varmap
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.flatten_all().unwrap().to_vec1().unwrap()))
        .collect();
    let mut opt = candle_nn::AdamW::new_lr(adapter.all_vars(), 1e-2).unwrap();
    let first: f32 = loss(&s).to_scalar().unwrap();
    for _ in 0..20 {
        opt.backward_step(&loss(&s)).unwrap();
    }
    let last: f32 = loss(&s).to_scalar().unwrap();
    assert!(
        last < first,
        "the adapter did not lower the loss: {first} -> {last}"
    );
    let data = s.varmap.data().lock().unwrap();
    for (k, v) in &base {
        let now: Vec<f32> = data[k].flatten_all().unwrap().to_vec1().unwrap();
        assert!(now == *v, "{k} changed");
    }
}

#[test]
fn adapters_round_trip_in_pefts_layout_and_bad_ones_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = setup(DType::F32);
    let adapter = attach(&mut s, DType::F32);
    randomise_b(&adapter);
    let expected = logits(&s.llama);
    let files = AdapterFiles::new(dir.path());
    files
        .write(&lora_config(), Some("tiny-test"), &adapter)
        .unwrap();

    // PEFT's file layout: the config's fields, and the tensors under PEFT's names and shapes.
    let peft: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("adapter_config.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(peft["peft_type"], "LORA");
    assert_eq!(peft["r"], 2);
    assert_eq!(peft["lora_alpha"], 4.0);
    assert_eq!(peft["target_modules"][2], "down_proj");
    let tensors =
        candle_core::safetensors::load(dir.path().join("adapter_model.safetensors"), &Device::Cpu)
            .unwrap();
    assert_eq!(tensors.len(), 2 * 3 * 2);
    let a = &tensors["base_model.model.model.layers.0.self_attn.q_proj.lora_A.weight"];
    assert_eq!(a.dims(), &[2, 32]);
    let b = &tensors["base_model.model.model.layers.1.mlp.down_proj.lora_B.weight"];
    assert_eq!(b.dims(), &[32, 2]);

    // Read back onto the same base weights: the same logits.
    let base = VarBuilder::from_varmap(&s.varmap, DType::F32, &Device::Cpu);
    let mut reloaded = Llama::load(base.pp("llm"), &config()).unwrap();
    let cfg = files.config().unwrap();
    assert_eq!(cfg, lora_config());
    let vb = files.weights(DType::F32, &Device::Cpu).unwrap();
    reloaded
        .attach_lora(&cfg, &vb, &files.weights_file())
        .unwrap();
    assert_eq!(max_abs_diff(&expected, &logits(&reloaded)), 0.0);

    // Another method, a pattern, an unknown module: errors that name the file and the field.
    let path = dir.path().join("adapter_config.json");
    for (text, says) in [
        (
            r#"{"peft_type": "PREFIX_TUNING", "r": 2, "lora_alpha": 4, "target_modules": ["q_proj"]}"#,
            "PREFIX_TUNING",
        ),
        (
            r#"{"peft_type": "LORA", "r": 2, "lora_alpha": 4, "target_modules": ".*proj"}"#,
            "pattern",
        ),
        (
            r#"{"peft_type": "LORA", "r": 2, "lora_alpha": 4, "target_modules": ["qkv"]}"#,
            "qkv",
        ),
        (
            r#"{"peft_type": "LORA", "r": 0, "lora_alpha": 4, "target_modules": ["q_proj"]}"#,
            "rank 0",
        ),
    ] {
        std::fs::write(&path, text).unwrap();
        let e = files.config().unwrap_err().to_string();
        assert!(e.contains("adapter_config.json") && e.contains(says), "{e}");
    }
    // A rank that does not match the tensors: the error names the file and the tensor.
    let wrong = LoraConfig {
        rank: 3,
        ..lora_config()
    };
    let mut fresh = Llama::load(base.pp("llm"), &config()).unwrap();
    let e = fresh
        .attach_lora(&wrong, &vb, &files.weights_file())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("adapter_model.safetensors") && e.contains("layers.0.self_attn.q_proj"),
        "{e}"
    );
}

#[test]
fn a_hand_written_peft_adapter_equals_its_weights_merged_by_hand() {
    // The layout PEFT's `save_pretrained` writes for LlamaForCausalLM with r = 1, α = 2 on
    // q_proj (dropout and inference_mode as PEFT leaves them): scale 2, W' = W + 2·B·A.
    let dir = tempfile::tempdir().unwrap();
    let s = setup(DType::F32);
    let dev = Device::Cpu;
    let mut adapter = std::collections::HashMap::new();
    let mut merged: std::collections::HashMap<String, Tensor> = s
        .varmap
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().copy().unwrap()))
        .collect();
    for layer in 0..2 {
        let a = Tensor::randn(0.0f32, 0.3, (1, 32), &dev).unwrap();
        let b = Tensor::randn(0.0f32, 0.3, (32, 1), &dev).unwrap();
        let w = format!("llm.model.layers.{layer}.self_attn.q_proj.weight");
        let by_hand = (&merged[&w] + (b.matmul(&a).unwrap() * 2.0).unwrap()).unwrap();
        merged.insert(w, by_hand);
        adapter.insert(peft_name(layer, "q_proj", "lora_A"), a);
        adapter.insert(peft_name(layer, "q_proj", "lora_B"), b);
    }
    candle_core::safetensors::save(&adapter, dir.path().join("adapter_model.safetensors")).unwrap();
    std::fs::write(
        dir.path().join("adapter_config.json"),
        r#"{"alpha_pattern": {}, "auto_mapping": null, "base_model_name_or_path": "tiny",
            "bias": "none", "fan_in_fan_out": false, "inference_mode": true,
            "init_lora_weights": true, "layers_pattern": null, "layers_to_transform": null,
            "lora_alpha": 2, "lora_dropout": 0.05, "modules_to_save": null, "peft_type": "LORA",
            "r": 1, "rank_pattern": {}, "revision": null, "target_modules": ["q_proj"],
            "task_type": "CAUSAL_LM", "use_dora": false, "use_rslora": false}"#,
    )
    .unwrap();
    let files = AdapterFiles::new(dir.path());
    let cfg = files.config().unwrap();
    assert_eq!((cfg.rank, cfg.scale()), (1, 2.0));
    let base = VarBuilder::from_varmap(&s.varmap, DType::F32, &dev);
    let mut adapted = Llama::load(base.pp("llm"), &config()).unwrap();
    let vb = files.weights(DType::F32, &dev).unwrap();
    adapted
        .attach_lora(&cfg, &vb, &files.weights_file())
        .unwrap();
    assert_eq!(adapted.adapted(), 2);
    let by_hand = Llama::load(
        VarBuilder::from_tensors(merged, DType::F32, &dev).pp("llm"),
        &config(),
    )
    .unwrap();
    let d = max_abs_diff(&logits(&adapted), &logits(&by_hand));
    assert!(d < 1e-4, "adapted and hand-merged logits differ by {d}");
    assert!(max_abs_diff(&logits(&adapted), &logits(&s.llama)) > 1e-3);
}

/// Decoding through q8_0 copies (q, k, v fused; gate and up fused) keeps the prefill exact and
/// the decoded token's logits close; an adapter attached afterwards is not bypassed.
#[test]
fn quantised_decoding_stays_close_and_respects_a_later_adapter() {
    let varmap = VarMap::new();
    let cfg = config();
    // Loading creates the variables.
    Llama::load(
        VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu),
        &cfg,
    )
    .unwrap();
    // Fixed weights (candle's initialiser cannot be seeded): the bounds below hold for these.
    let mut names: Vec<String> = varmap.data().lock().unwrap().keys().cloned().collect();
    names.sort();
    for (k, name) in names.iter().enumerate() {
        let data = varmap.data().lock().unwrap();
        let v = &data[name];
        let n = v.as_tensor().elem_count();
        let scale = if name.contains("embed") { 0.5 } else { 0.08 };
        let values: Vec<f32> = (0..n)
            .map(|i| {
                if name.contains("norm") {
                    1.0
                } else {
                    scale * ((i as f32 * 0.7371 + k as f32 * 1.913).sin())
                }
            })
            .collect();
        v.set(&Tensor::from_vec(values, v.as_tensor().shape(), &Device::Cpu).unwrap())
            .unwrap();
    }
    let mut llama = Llama::load(
        VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu),
        &cfg,
    )
    .unwrap();
    let run = |l: &Llama| -> (Vec<f32>, Vec<f32>) {
        // Past the rows a pass runs on quantised copies: this prompt is f32 in both.
        let ids = Tensor::new(
            &[[
                3u32, 1, 4, 1, 5, 9, 2, 6, 5, 3, 5, 8, 9, 7, 9, 3, 2, 3, 8, 4,
            ]],
            &Device::Cpu,
        )
        .unwrap();
        let mut cache = Cache::default();
        let prefill = l
            .forward_embeds(&l.embed_ids(&ids).unwrap(), 0, Some(&mut cache), Ops::Fused)
            .unwrap();
        let next = Tensor::new(&[[9u32]], &Device::Cpu).unwrap();
        let decoded = l
            .forward_embeds(
                &l.embed_ids(&next).unwrap(),
                20,
                Some(&mut cache),
                Ops::Fused,
            )
            .unwrap();
        (
            prefill.flatten_all().unwrap().to_vec1().unwrap(),
            decoded.flatten_all().unwrap().to_vec1().unwrap(),
        )
    };
    let max_diff = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max)
    };
    let (prefill, decoded) = run(&llama);
    llama
        .quantize_decoding(Some(candle_core::quantized::GgmlDType::Q8_0))
        .unwrap();
    let (q_prefill, q_decoded) = run(&llama);
    assert_eq!(prefill, q_prefill, "prefill stays f32");
    let spread = decoded.iter().fold(0f32, |m, v| m.max(v.abs()));
    let d = max_diff(&decoded, &q_decoded);
    println!("|Δ| {d} of logits up to {spread}");
    assert!(
        d > 0.0 && d < 0.02 * spread,
        "|Δ| {d} of logits up to {spread}"
    );
    // An adapter attached after quantising is honoured: the quantised model with it matches
    // the f32 model with it up to q8_0's error, and the adapter moves the logits far more.
    let lora = LoraConfig {
        rank: 2,
        alpha: 2.0,
        targets: vec!["q_proj".into(), "up_proj".into()],
        rslora: false,
    };
    let vars = VarMap::new();
    let attach = |l: &mut Llama| {
        l.attach_lora(
            &lora,
            &VarBuilder::from_varmap(&vars, DType::F32, &Device::Cpu),
            std::path::Path::new("<test>"),
        )
        .unwrap()
    };
    attach(&mut llama);
    for (name, v) in vars.data().lock().unwrap().iter() {
        let n = v.as_tensor().elem_count();
        let values: Vec<f32> = (0..n).map(|i| 1.5 * (i as f32 * 1.37).cos()).collect();
        v.set(&Tensor::from_vec(values, v.as_tensor().shape(), &Device::Cpu).unwrap())
            .unwrap();
        assert!(name.contains("lora_"));
    }
    let (_, adapted) = run(&llama);
    let mut plain = Llama::load(
        VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu),
        &cfg,
    )
    .unwrap();
    attach(&mut plain);
    let (_, adapted_f32) = run(&plain);
    let (error, effect) = (
        max_diff(&adapted, &adapted_f32),
        max_diff(&adapted_f32, &decoded),
    );
    println!("adapter: q8_0 error {error}, adapter's effect {effect}");
    assert!(
        error < 0.02 * spread && effect > 10.0 * error,
        "{error} {effect}"
    );
    let e = llama
        .quantize_decoding(Some(candle_core::quantized::GgmlDType::Q8_0))
        .unwrap_err()
        .to_string();
    assert!(e.contains("merge the LoRA adapter"), "{e}");
}

/// Every variable set to noise of its own scale (the norms too, which load as ones).
fn scramble(varmap: &VarMap) {
    for v in varmap.all_vars() {
        let noise = Tensor::randn(0f32, 0.3, v.shape(), &Device::Cpu).unwrap();
        v.set(&(v.as_tensor() + noise).unwrap()).unwrap();
    }
}

/// The graph's logits at every position of `ids`, fed as one prompt.
fn graph_logits(llama: &Llama, ids: &[u32]) -> Vec<Vec<f32>> {
    let x = llama
        .embed_ids(
            &Tensor::new(ids, &Device::Cpu)
                .unwrap()
                .unsqueeze(0)
                .unwrap(),
        )
        .unwrap();
    llama
        .forward_embeds(&x, 0, None, Ops::Fused)
        .unwrap()
        .squeeze(0)
        .unwrap()
        .to_vec2()
        .unwrap()
}

/// The row decoder is a second implementation of the same pass: against the graph's logits at
/// every position, prompt then one token at a time, for both RoPE layouts and an untied head,
/// and after taking positions back.
#[test]
fn the_row_decoder_gives_the_graphs_logits() {
    let dev = Device::Cpu;
    for (interleaved, tied) in [(false, true), (true, false)] {
        let cfg = LlamaConfig {
            rope_interleaved: interleaved,
            tie_embeddings: tied,
            ..config()
        };
        let varmap = VarMap::new();
        let llama = Llama::load(VarBuilder::from_varmap(&varmap, DType::F32, &dev), &cfg).unwrap();
        scramble(&varmap);
        let ids = [1u32, 9, 4, 17, 3, 8, 2];
        let full = graph_logits(&llama, &ids);
        let rows = llama.row_decoder().unwrap();
        let close = |a: &[f32], b: &[f32], what: &str| {
            let diff = a
                .iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f32::max);
            assert!(
                a.len() == b.len() && diff < 1e-4,
                "{what}: max |Δlogit| {diff}"
            );
        };
        let mut cache = super::RowCache::default();
        let hidden = rows
            .forward(&rows.embed(&ids[..4]).unwrap(), &mut cache)
            .unwrap();
        let all = rows.logits(&hidden);
        for p in 0..4 {
            close(
                &all[p * 50..(p + 1) * 50],
                &full[p],
                &format!("prompt row {p}"),
            );
        }
        for (p, id) in ids.iter().enumerate().skip(4) {
            let hidden = rows
                .forward(&rows.embed(&[*id]).unwrap(), &mut cache)
                .unwrap();
            close(
                &rows.last_logits(&hidden),
                &full[p],
                &format!("token at {p}"),
            );
        }
        assert_eq!(cache.len(), 7);
        cache.truncate(3);
        assert_eq!(cache.len(), 3);
        let hidden = rows
            .forward(&rows.embed(&ids[3..5]).unwrap(), &mut cache)
            .unwrap();
        close(
            &rows.last_logits(&hidden),
            &full[4],
            "after taking positions back",
        );
        // A pass beyond the context, and rows of the wrong width, are errors.
        assert!(rows.forward(&vec![0.0; 32 * 60], &mut cache).is_err());
        assert!(rows.forward(&[0.0; 31], &mut cache).is_err());
        assert!(rows.embed(&[50]).is_err());
    }
}

/// Decoding from quantised rows gives what candle's graph gives from the same quantised copies,
/// token by token (q8_0 nearer f32 than q4_0); a prompt long enough to spread its attention
/// over rayon's threads gives the graph's f32 logits.
#[test]
fn quantised_rows_decode_close_to_f32_and_long_prompts_match_the_graph() {
    let dev = Device::Cpu;
    let cfg = LlamaConfig {
        max_position: 256,
        ..config()
    };
    let varmap = VarMap::new();
    let llama = Llama::load(VarBuilder::from_varmap(&varmap, DType::F32, &dev), &cfg).unwrap();
    scramble(&varmap);
    // 120 positions: 120 · 4 heads · 120 · 8 multiply-adds, past the parallel threshold.
    let ids: Vec<u32> = (0..120u32).map(|i| (i * 7 + 3) % 50).collect();
    let full = graph_logits(&llama, &ids);
    let max_diff = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    };
    let argmax = |l: &[f32]| {
        l.iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| i)
    };
    let f32_rows = llama.row_decoder().unwrap();
    let mut cache = super::RowCache::default();
    let hidden = f32_rows
        .forward(&f32_rows.embed(&ids[..110]).unwrap(), &mut cache)
        .unwrap();
    let prompt = f32_rows.logits(&hidden);
    for p in [0, 57, 109] {
        let d = max_diff(&prompt[p * 50..(p + 1) * 50], &full[p]);
        assert!(d < 1e-3, "prompt row {p}: max |Δlogit| {d}");
    }
    // Token by token after the prompt: f32 rows, then each quantised format.
    let decode = |rows: &super::RowDecoder| -> Vec<Vec<f32>> {
        let mut cache = super::RowCache::default();
        rows.forward(&rows.embed(&ids[..110]).unwrap(), &mut cache)
            .unwrap();
        ids[110..]
            .iter()
            .map(|id| {
                let h = rows
                    .forward(&rows.embed(&[*id]).unwrap(), &mut cache)
                    .unwrap();
                rows.last_logits(&h)
            })
            .collect()
    };
    let reference = decode(&f32_rows);
    for (p, l) in reference.iter().enumerate() {
        let d = max_diff(l, &full[110 + p]);
        assert!(d < 1e-3, "f32 token {p}: max |Δlogit| {d}");
    }
    // Candle's graph decoding from quantised copies is the independent reference: the same
    // blocks, the same q8_0 copy of each input row.
    let spread = reference
        .iter()
        .flatten()
        .fold(0.0f32, |m, v| m.max(v.abs()));
    let mut from_f32 = Vec::new();
    for (format, dtype) in [
        (
            super::RowFormat::Q8_0,
            candle_core::quantized::GgmlDType::Q8_0,
        ),
        (
            super::RowFormat::Q4_0,
            candle_core::quantized::GgmlDType::Q4_0,
        ),
    ] {
        let mut rows = llama.row_decoder().unwrap();
        rows.quantize(format).unwrap();
        let got = decode(&rows);
        let mut graph =
            Llama::load(VarBuilder::from_varmap(&varmap, DType::F32, &dev), &cfg).unwrap();
        graph.quantize_decoding(Some(dtype)).unwrap();
        let mut cache = super::Cache::default();
        let prompt = graph
            .embed_ids(
                &Tensor::new(&ids[..110], &dev)
                    .unwrap()
                    .unsqueeze(0)
                    .unwrap(),
            )
            .unwrap();
        graph
            .forward_hidden(&prompt, 0, Some(&mut cache), Ops::Fused)
            .unwrap();
        for (p, id) in ids[110..].iter().enumerate() {
            let x = graph
                .embed_ids(&Tensor::new(&[[*id]], &dev).unwrap())
                .unwrap();
            let h = graph
                .forward_hidden(&x, 110 + p, Some(&mut cache), Ops::Fused)
                .unwrap();
            let want: Vec<f32> = graph
                .logits(&h.squeeze(0).unwrap())
                .unwrap()
                .squeeze(0)
                .unwrap()
                .to_vec1()
                .unwrap();
            let d = max_diff(&got[p], &want);
            assert!(
                d < 1e-3 * spread,
                "{format:?} token {p}: max |Δlogit| {d} against the graph"
            );
            assert_eq!(argmax(&got[p]), argmax(&want), "{format:?} token {p}");
        }
        let d = got
            .iter()
            .zip(&reference)
            .map(|(a, b)| max_diff(a, b))
            .fold(0.0, f32::max);
        assert!(d > 0.0, "{format:?} rounds the weights");
        from_f32.push(d);
    }
    assert!(
        from_f32[0] < from_f32[1],
        "q8_0 keeps more than q4_0: {from_f32:?}"
    );
    // Rows that are not whole blocks of 32 cannot be quantised.
    let odd = LlamaConfig {
        hidden_size: 24,
        num_heads: 3,
        num_kv_heads: 3,
        ..config()
    };
    let varmap = VarMap::new();
    let small = Llama::load(VarBuilder::from_varmap(&varmap, DType::F32, &dev), &odd).unwrap();
    let mut rows = small.row_decoder().unwrap();
    assert!(rows.quantize(super::RowFormat::Q8_0).is_err());
}

/// Every variable of `map` from a fixed sequence (candle's CPU generator takes no seed), so
/// that a bound holds for these numbers, not for one draw: norms about 1, the rest about 0,
/// within ±0.6; each variable, in name order, takes the next `seed`.
fn fill_fixed(map: &VarMap, seed: &mut u64) {
    let mut vars: Vec<(String, candle_core::Var)> = map
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(n, v)| (n.clone(), v.clone()))
        .collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    for (name, var) in vars {
        *seed += 1;
        let centre = if name.contains("norm") { 1.0 } else { 0.0 };
        let values: Vec<f32> = super::q8::tests::values(var.elem_count(), *seed)
            .into_iter()
            .map(|v| centre + 0.4 * v)
            .collect();
        var.set(&Tensor::from_vec(values, var.shape(), &Device::Cpu).unwrap())
            .unwrap();
    }
}

/// Q4_1 rows decode from the base weights' own blocks with the adapter beside them: against
/// candle's graph over the same blocks (the base rounded to Q4_1 and the tied head to q8_0
/// first, so that both read the same weights) with the adapter unmerged in f32, they differ
/// only by the q8_0 rounding of each input row. That is a small part of what the adapter
/// moves, and merging first and rounding the merged weights to Q4_1 moves the logits
/// several times further (with these weights: 0.29, 6.7 and 2.6).
#[test]
fn q4_1_rows_keep_the_adapter_beside_the_bases_own_blocks() {
    use candle_core::quantized::k_quants::{BlockQ8_0, GgmlType};
    let mut s = setup(DType::F32);
    let mut seed = 7;
    fill_fixed(&s.varmap, &mut seed);
    for (name, var) in s.varmap.data().lock().unwrap().iter() {
        let w: Vec<f32> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        let k = var.dims()[var.dims().len() - 1];
        let held = if name.ends_with("proj.weight") {
            super::q4::Q4Rows::new(&w, k).dequantize()
        } else if name.contains("embed_tokens") {
            let mut blocks = vec![BlockQ8_0::zeros(); w.len() / 32];
            BlockQ8_0::from_float(&w, &mut blocks);
            let mut back = vec![0.0; w.len()];
            BlockQ8_0::to_float(&blocks, &mut back);
            back
        } else {
            continue;
        };
        var.set(&Tensor::from_vec(held, var.shape(), &Device::Cpu).unwrap())
            .unwrap();
    }
    let ids = [1u32, 9, 4, 17, 3, 8, 2, 30, 41, 12];
    let base = graph_logits(&s.llama, &ids);
    let adapter = attach(&mut s, DType::F32);
    fill_fixed(&adapter, &mut seed);
    let want = graph_logits(&s.llama, &ids);
    let max_diff = |a: &[Vec<f32>], b: &[Vec<f32>]| -> f32 {
        a.iter()
            .zip(b)
            .flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y).abs()))
            .fold(0.0, f32::max)
    };
    let moved = max_diff(&base, &want);
    let decode = |rows: &super::RowDecoder| -> Vec<Vec<f32>> {
        let mut cache = super::RowCache::default();
        // Five positions in one pass (a group of four and one more), then one at a time.
        let hidden = rows
            .forward(&rows.embed(&ids[..5]).unwrap(), &mut cache)
            .unwrap();
        let mut got: Vec<Vec<f32>> = rows
            .logits(&hidden)
            .chunks(50)
            .map(<[f32]>::to_vec)
            .collect();
        for id in &ids[5..] {
            let hidden = rows
                .forward(&rows.embed(&[*id]).unwrap(), &mut cache)
                .unwrap();
            got.push(rows.last_logits(&hidden));
        }
        got
    };
    let mut beside = s.llama.row_decoder().unwrap();
    beside.quantize(super::RowFormat::Q4_1).unwrap();
    let beside = max_diff(&decode(&beside), &want);
    s.llama.merge_lora().unwrap();
    let mut merged = s.llama.row_decoder().unwrap();
    merged.quantize(super::RowFormat::Q4_1).unwrap();
    let merged = max_diff(&decode(&merged), &want);
    assert!(
        beside < 0.1 * moved,
        "beside {beside}; the adapter moves {moved}"
    );
    assert!(merged > 3.0 * beside, "merged {merged}, beside {beside}");
}

/// A quantised matrix with adapters beside it gives the base blocks' product plus each
/// adapter's `s · B (A x)` on its own output rows, computed here in f64 from the same blocks.
#[test]
fn an_adapter_beside_q4_1_rows_adds_on_its_own_output_rows() {
    use super::rows::{Side, Weight};
    let (n, k, rank) = (96, 64, 2);
    let values = |len: usize| -> Vec<f32> {
        Tensor::randn(0f32, 1.0, len, &Device::Cpu)
            .unwrap()
            .to_vec1()
            .unwrap()
    };
    let base = values(n * k);
    // On q (rows 0..32) and v (64..96) of a stacked q, k, v.
    let sides: Vec<Side> = [0usize, 64]
        .iter()
        .enumerate()
        .map(|(i, &offset)| Side {
            offset,
            a: values(rank * k),
            b: values(32 * rank),
            rank,
            scale: 0.5 + i as f32,
        })
        .collect();
    let t = Tensor::from_slice(&base, (n, k), &Device::Cpu).unwrap();
    // The merged weight serves prompts only: any matrix of the shape will do here.
    let mut w = Weight::adapted(&t.zeros_like().unwrap(), &t, sides.clone()).unwrap();
    let x = values(3 * k);
    // By hand: the adapters' updates, in f64.
    let mut delta = vec![0.0f64; 3 * n];
    for side in &sides {
        for i in 0..3 {
            let xi = &x[i * k..(i + 1) * k];
            let ax: Vec<f64> = (0..rank)
                .map(|r| (0..k).map(|c| f64::from(side.a[r * k + c] * xi[c])).sum())
                .collect();
            for j in 0..32 {
                let bax: f64 = (0..rank)
                    .map(|r| f64::from(side.b[j * rank + r]) * ax[r])
                    .sum();
                delta[i * n + side.offset + j] += f64::from(side.scale) * bax;
            }
        }
    }
    w.quantize_for_test(super::RowFormat::Q4_1, k);
    let blocks = super::q4::Q4Rows::new(&base, k);
    let mut want = vec![0.0; 3 * n];
    blocks.matmul(&x, &mut want);
    let mut got = vec![0.0; 3 * n];
    w.apply_for_test(&x, k, &mut got);
    let mut moved = 0.0f64;
    for (i, (g, b)) in got.iter().zip(&want).enumerate() {
        let want = f64::from(*b) + delta[i];
        assert!(
            (f64::from(*g) - want).abs() < 1e-3,
            "q4_1 {i}: {g} against {want}"
        );
        moved = moved.max(delta[i].abs());
    }
    assert!(moved > 1.0, "the adapters change the product: {moved}");
    // Rows k (32..64) carry no adapter: there the product is the blocks' alone.
    for i in 0..3 {
        for j in 32..64 {
            assert_eq!(got[i * n + j], want[i * n + j]);
        }
    }
    // An adapter that does not fit the matrix is refused.
    let wide = Side {
        offset: 80,
        ..sides[0].clone()
    };
    assert!(Weight::adapted(&t, &t, vec![wide]).is_err());
}
