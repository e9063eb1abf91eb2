use super::*;
use crate::backbone::BackboneSpec;
use crate::checkpoint::ADAPTER;
use crate::model::SceneLlmModel;
use crate::model::{AdapterFiles, Llama, LoraConfig};
use candle_core::{DType, Device};

fn config(stage: Stage) -> TrainConfig {
    TrainConfig {
        stage,
        learning_rate: 2e-2,
        warmup_steps: 2,
        total_steps: 40,
        clip_norm: 1.0,
        weight_decay: 0.0,
    }
}

fn examples() -> Vec<Example> {
    let ex = |f: f32, p: &str, a: &str| Example {
        features: vec![f; 2 * 6],
        goal: Vec::new(),
        prompt: p.into(),
        answer: a.into(),
        follow: Vec::new(),
    };
    vec![
        ex(0.5, "w1 w2 w3", "w4 w5"),
        ex(-0.5, "w1 w2 w3", "w6 w7"),
        ex(0.1, "w8 w9", "w10"),
    ]
}

/// Logits of a text-only sequence: what the base alone computes.
fn text_logits(llama: &Llama) -> Vec<f32> {
    let ids = Tensor::new(&[3u32, 9, 4, 11, 5], &Device::Cpu)
        .unwrap()
        .unsqueeze(0)
        .unwrap();
    llama
        .forward_embeds(&llama.embed_ids(&ids).unwrap(), 0, None, Ops::Fused)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}

fn base(dir: &Path) -> (Backbone, Llama) {
    let (original, _vars) = crate::model::tests::write_hf_checkpoint(dir, 2);
    (BackboneSpec::Hf(dir.into()).resolve().unwrap(), original)
}

#[test]
fn stage_one_on_a_pretrained_base_leaves_it_bit_identical() {
    let dir = tempfile::tempdir().unwrap();
    let (backbone, original) = base(&dir.path().join("base"));
    let mut t = Trainer::pretrained(backbone, 6, config(Stage::One), 3).unwrap();
    assert_eq!(text_logits(&t.model().llama), text_logits(&original));
    let first = t.step(&examples()).unwrap();
    for _ in 0..5 {
        t.step(&examples()).unwrap();
    }
    assert!(t.loss(&examples()[0]).unwrap().to_scalar::<f32>().unwrap() < first);
    assert_eq!(text_logits(&t.model().llama), text_logits(&original));
    assert!(t
        .model()
        .parameters()
        .unwrap()
        .iter()
        .all(|(n, _)| n.starts_with("projector.")));
    // Its checkpoint holds the projection, names the base, and copies nothing of it.
    let ckpt = dir.path().join("ckpt");
    t.save(&ckpt).unwrap();
    let files = crate::checkpoint::files(&ckpt).unwrap();
    assert!(!files.join("llm.safetensors").exists());
    assert!(!files.join("tokenizer.json").exists());
    let back = Trainer::on(SceneLlmModel::load(&ckpt).unwrap(), t.schedule().clone());
    assert_eq!(back.card().backbone, t.card().backbone);
    let ex = &examples()[1];
    assert_eq!(
        back.loss(ex).unwrap().to_scalar::<f32>().unwrap(),
        t.loss(ex).unwrap().to_scalar::<f32>().unwrap()
    );
}

#[test]
fn lora_trains_reloads_exactly_and_merges_to_the_same_model() {
    let dir = tempfile::tempdir().unwrap();
    let (backbone, original) = base(&dir.path().join("base"));
    let mut t = Trainer::pretrained(backbone, 6, config(Stage::Two), 3).unwrap();
    let cfg = LoraConfig {
        rank: 4,
        alpha: 8.0,
        targets: vec!["q_proj".into(), "v_proj".into(), "gate_proj".into()],
        rslora: false,
    };
    t.model_mut().attach_lora(cfg.clone(), 5).unwrap();
    // B starts at zero: the adapter changes nothing yet.
    assert_eq!(text_logits(&t.model().llama), text_logits(&original));
    let data = examples();
    let first = t.step(&data).unwrap();
    let mut last = first;
    for _ in 0..29 {
        last = t.step(&data).unwrap();
    }
    assert!(last < first * 0.5, "loss {first} → {last}");
    assert_ne!(text_logits(&t.model().llama), text_logits(&original));
    let names: Vec<String> = t
        .model()
        .parameters()
        .unwrap()
        .into_iter()
        .map(|p| p.0)
        .collect();
    assert!(names.iter().all(|n| !n.starts_with("llm.")), "{names:?}");
    assert_eq!(
        names.iter().filter(|n| n.contains("lora_")).count(),
        2 * 3 * 2
    );

    let ckpt = dir.path().join("ckpt");
    t.save(&ckpt).unwrap();
    let files = crate::checkpoint::files(&ckpt).unwrap();
    assert!(!files.join("llm.safetensors").exists());
    assert_eq!(
        AdapterFiles::new(&files.join(ADAPTER)).config().unwrap(),
        cfg
    );
    let resumed = Trainer::resume(&ckpt, None).unwrap();
    let merged = SceneLlmModel::load(&ckpt).unwrap().merged().unwrap();
    assert_eq!(merged.llama.adapted(), 0);
    let merged = Trainer::on(merged, t.schedule().clone());
    for ex in &data {
        let own = t.loss(ex).unwrap().to_scalar::<f32>().unwrap();
        assert_eq!(resumed.loss(ex).unwrap().to_scalar::<f32>().unwrap(), own);
        let m = merged.loss(ex).unwrap().to_scalar::<f32>().unwrap();
        assert!((m - own).abs() < 1e-5, "merged {m} vs {own}");
    }
    // Training goes on from the saved moments as if never stopped.
    let mut straight = t;
    let mut resumed = resumed;
    straight.step(&data).unwrap();
    resumed.step(&data).unwrap();
    assert_eq!(
        straight.model().parameters().unwrap(),
        resumed.model().parameters().unwrap()
    );
}

#[test]
fn a_base_fine_tuned_whole_saves_its_weights() {
    let dir = tempfile::tempdir().unwrap();
    let (backbone, original) = base(&dir.path().join("base"));
    let mut t = Trainer::pretrained(backbone, 6, config(Stage::Two), 3).unwrap();
    t.model_mut().fine_tune_whole().unwrap();
    assert_eq!(text_logits(&t.model().llama), text_logits(&original));
    for _ in 0..3 {
        t.step(&examples()).unwrap();
    }
    assert_ne!(text_logits(&t.model().llama), text_logits(&original));
    let ckpt = dir.path().join("ckpt");
    t.save(&ckpt).unwrap();
    assert!(crate::checkpoint::files(&ckpt)
        .unwrap()
        .join("llm.safetensors")
        .exists());
    let back = SceneLlmModel::load(&ckpt).unwrap();
    assert_eq!(text_logits(&back.llama), text_logits(&t.model().llama));
    let lora = LoraConfig {
        rank: 2,
        alpha: 2.0,
        targets: vec!["q_proj".into()],
        rslora: false,
    };
    let mut back = back;
    let e = back.attach_lora(lora, 1).unwrap_err().to_string();
    assert!(e.contains("do not mix"), "{e}");
}

/// Hugging Face weights stored in bf16 train whole as f32 variables.
#[test]
fn a_bf16_base_fine_tunes_whole() {
    let dir = tempfile::tempdir().unwrap();
    let at = dir.path().join("base");
    let _ = crate::model::tests::write_hf_checkpoint(&at, 2);
    let file = at.join("model.safetensors");
    let bf16: HashMap<String, Tensor> = candle_core::safetensors::load(&file, &Device::Cpu)
        .unwrap()
        .into_iter()
        .map(|(n, t)| (n, t.to_dtype(DType::BF16).unwrap()))
        .collect();
    candle_core::safetensors::save(&bf16, &file).unwrap();
    let backbone = BackboneSpec::Hf(at).resolve().unwrap();
    let mut t = Trainer::pretrained(backbone, 6, config(Stage::Two), 3).unwrap();
    t.model_mut().fine_tune_whole().unwrap();
    let first = t.step(&examples()).unwrap();
    for _ in 0..4 {
        t.step(&examples()).unwrap();
    }
    assert!(t.loss(&examples()[0]).unwrap().to_scalar::<f32>().unwrap() < first);
    assert!(t
        .model()
        .parameters()
        .unwrap()
        .iter()
        .any(|(n, _)| n.starts_with("llm.model.layers.1.mlp.up_proj")));
}

#[test]
fn a_checkpoint_refuses_other_base_weights() {
    let dir = tempfile::tempdir().unwrap();
    let at = dir.path().join("base");
    let (backbone, _) = base(&at);
    let t = Trainer::pretrained(backbone, 6, config(Stage::One), 3).unwrap();
    let ckpt = dir.path().join("ckpt");
    t.save(&ckpt).unwrap();
    // Other weights of the same shapes in the same place.
    let _ = crate::model::tests::write_hf_checkpoint(&at, 2);
    let e = SceneLlmModel::load(&ckpt).err().unwrap().to_string();
    assert!(
        e.contains("state.json") && e.contains("model.safetensors") && e.contains("SHA-256"),
        "{e}"
    );
}

/// A bundled checkpoint names its base by a path relative to its folder (`base`, fetched
/// beside it): it loads from wherever the folder is, as the original did, and without the base
/// the error names the absent folder and the checkpoint.
#[test]
fn a_checkpoint_finds_its_base_beside_it_by_a_relative_path() {
    let dir = tempfile::tempdir().unwrap();
    let (backbone, _) = base(&dir.path().join("elsewhere"));
    let mut t = Trainer::pretrained(backbone, 6, config(Stage::Two), 3).unwrap();
    t.model_mut()
        .attach_lora(
            LoraConfig {
                rank: 2,
                alpha: 4.0,
                targets: vec!["q_proj".into(), "v_proj".into()],
                rslora: false,
            },
            5,
        )
        .unwrap();
    t.step(&examples()).unwrap();
    let ckpt = dir.path().join("ckpt");
    t.save(&ckpt).unwrap();
    let want = text_logits(&SceneLlmModel::load(&ckpt).unwrap().merged().unwrap().llama);
    // The bundle: the step's files flat, the base moved into it, its path made relative.
    let bundle = dir.path().join("moved").join("bundle");
    std::fs::create_dir_all(bundle.join(ADAPTER)).unwrap();
    let files = crate::checkpoint::files(&ckpt).unwrap();
    for entry in std::fs::read_dir(&files).unwrap() {
        let p = entry.unwrap().path();
        if p.is_file() {
            std::fs::copy(&p, bundle.join(p.file_name().unwrap())).unwrap();
        }
    }
    for entry in std::fs::read_dir(files.join(ADAPTER)).unwrap() {
        let p = entry.unwrap().path();
        std::fs::copy(&p, bundle.join(ADAPTER).join(p.file_name().unwrap())).unwrap();
    }
    std::fs::rename(dir.path().join("elsewhere"), bundle.join("base")).unwrap();
    let state = bundle.join("state.json");
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&state).unwrap()).unwrap();
    json["backbone"]["path"] = "base".into();
    std::fs::write(&state, json.to_string()).unwrap();
    let got = text_logits(
        &SceneLlmModel::load(&bundle)
            .unwrap()
            .merged()
            .unwrap()
            .llama,
    );
    assert_eq!(got, want);
    std::fs::remove_dir_all(bundle.join("base")).unwrap();
    let e = SceneLlmModel::load(&bundle).err().unwrap().to_string();
    assert!(
        e.contains("state.json") && e.contains("absent") && e.contains("base"),
        "{e}"
    );
}

/// The base's own embedding row of `word`, read apart from the projection.
fn word_embedding(model: &SceneLlmModel, base: &Llama, word: &str) -> Vec<f32> {
    let id = model.tokenizer().token_to_id(word).unwrap();
    let ids = Tensor::new(&[id], &Device::Cpu)
        .unwrap()
        .unsqueeze(0)
        .unwrap();
    base.embed_ids(&ids)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}

/// The projection of one voxel: `semantic`, then colour and position.
fn project(model: &SceneLlmModel, semantic: &[f32]) -> Vec<f32> {
    let mut f = semantic.to_vec();
    f.extend([0.3, 0.5, 0.1, 1.5, 0.9, -2.0]);
    let x = Tensor::from_vec(f, (1, semantic.len() + 6), &Device::Cpu).unwrap();
    model
        .projector
        .forward(&x)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}

#[test]
fn a_projection_started_on_the_words_maps_each_class_to_its_embedding() {
    let dir = tempfile::tempdir().unwrap();
    let (backbone, original) = base(&dir.path().join("base"));
    // Four classes whose phrases are single words of the base's tokenizer; semantic rows
    // of unit norm, correlated as real class vectors are (all share a common part).
    let names: Vec<String> = ["W3", "W7", "W12", "W20"].map(String::from).to_vec();
    let dim = 5;
    let mut vectors = Vec::new();
    for (k, _) in names.iter().enumerate() {
        let row: Vec<f32> = (0..dim)
            .map(|i| 0.6 + if i == k { 1.0 } else { 0.1 * (i + k) as f32 })
            .collect();
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
        vectors.extend(row.iter().map(|v| v / norm));
    }
    let table = crate::SemanticTable::new("test", dim, names.clone(), vectors).unwrap();
    let mut t = Trainer::pretrained(backbone, dim + 6, config(Stage::One), 3).unwrap();
    let (rank, worst) = t.model_mut().align_projection_to_words(&table).unwrap();
    assert_eq!(rank, 4);
    assert!(worst < 0.05, "{worst}");

    let relative = |a: &[f32], b: &[f32]| {
        let d: f32 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
        let n: f32 = b.iter().map(|y| y * y).sum();
        (d / n).sqrt()
    };
    for (k, name) in names.iter().enumerate() {
        let got = project(t.model(), table.row(k));
        let want = word_embedding(t.model(), &original, &name.to_lowercase());
        assert!(
            relative(&got, &want) < 0.05,
            "{name}: {}",
            relative(&got, &want)
        );
    }
    // A voxel of two classes, 3:1, lands on the same mixture of their words.
    let mixed: Vec<f32> = table
        .row(0)
        .iter()
        .zip(table.row(2))
        .map(|(a, b)| 0.75 * a + 0.25 * b)
        .collect();
    let want: Vec<f32> = word_embedding(t.model(), &original, "w3")
        .iter()
        .zip(word_embedding(t.model(), &original, "w12"))
        .map(|(a, b)| 0.75 * a + 0.25 * b)
        .collect();
    assert!(relative(&project(t.model(), &mixed), &want) < 0.05);
    // And it still trains.
    let first = t.step(&examples()).unwrap();
    for _ in 0..5 {
        t.step(&examples()).unwrap();
    }
    assert!(t.loss(&examples()[0]).unwrap().to_scalar::<f32>().unwrap() < first);
}

#[test]
fn a_base_too_narrow_for_a_pair_per_class_gets_a_map_of_half_its_width() {
    let dir = tempfile::tempdir().unwrap();
    let (backbone, original) = base(&dir.path().join("base"));
    // The base's 32 hidden units hold 16 pairs; 17 classes (one-hot semantic rows, so the
    // class map has rank 17) lose one direction.
    let n = 17;
    let names: Vec<String> = (0..n).map(|i| format!("W{}", i + 1)).collect();
    let vectors = (0..n * n)
        .map(|i| if i / n == i % n { 1.0 } else { 0.0 })
        .collect();
    let table = crate::SemanticTable::new("test", n, names, vectors).unwrap();
    let mut t = Trainer::pretrained(backbone, n + 6, config(Stage::One), 3).unwrap();
    let (rank, worst) = t.model_mut().align_projection_to_words(&table).unwrap();
    assert_eq!(rank, 16);
    assert!(worst > 1e-3 && worst < 1.0, "{worst}");
    // Each class still lands nearest its own word among the 17.
    let words: Vec<Vec<f32>> = (0..n)
        .map(|k| word_embedding(t.model(), &original, &format!("w{}", k + 1)))
        .collect();
    let cosine = |a: &[f32], b: &[f32]| {
        let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
        let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
        dot / (norm(a) * norm(b))
    };
    let mut nearest_own = 0;
    for k in 0..n {
        let y = project(t.model(), table.row(k));
        let best = (0..n)
            .max_by(|&a, &b| cosine(&y, &words[a]).total_cmp(&cosine(&y, &words[b])))
            .unwrap();
        nearest_own += usize::from(best == k);
    }
    assert!(nearest_own >= 15, "{nearest_own} of {n}");
}
