//! Pretrained backbones through the CLI, as a user with their own Llama runs them: a tiny
//! random Llama written here in Hugging Face's layout (config.json, model.safetensors, a
//! byte-level BPE tokenizer.json) and in GGUF, trained with LoRA, reloaded, planned and
//! evaluated with.

#![allow(clippy::unwrap_used)] // a test: a failed step is a failed test

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use candle_core::quantized::{gguf_file, GgmlDType, QTensor};
use candle_core::{Device, Tensor};
use planner::model::SceneLlmModel;
use planner::train::{Example, Trainer};

fn scene_llm() -> Command {
    Command::new(env!("CARGO_BIN_EXE_scene-llm"))
}

fn ok(run: &Output) -> String {
    let stderr = String::from_utf8_lossy(&run.stderr).into_owned();
    assert!(run.status.success(), "{stderr}");
    stderr
}

fn step_folder(ckpt: &Path) -> PathBuf {
    let step = std::fs::read_to_string(ckpt.join("latest")).unwrap();
    ckpt.join(step.trim())
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A random Llama's config: the vocabulary is [`tokens`] up to `vocab`.
#[derive(Clone, Copy, Debug)]
struct Shape {
    vocab: usize,
    hidden: usize,
    ffn: usize,
    layers: usize,
    heads: usize,
    kv_heads: usize,
    context: usize,
    rope_theta: f32,
    eps: f32,
}

/// The small model the training tests run.
const TINY: Shape = Shape {
    vocab: VOCAB,
    hidden: 32,
    ffn: 64,
    layers: 2,
    heads: 4,
    kv_heads: 2,
    context: CONTEXT,
    rope_theta: 10_000.0,
    eps: 1e-5,
};
const HIDDEN: usize = TINY.hidden;
const FFN: usize = TINY.ffn;
const LAYERS: usize = TINY.layers;

impl Shape {
    /// The config a checkpoint's state.json records for its base (`model`).
    fn of_checkpoint(model: &serde_json::Value) -> Shape {
        let n = |key: &str| model[key].as_u64().unwrap_or_else(|| panic!("{key}")) as usize;
        Shape {
            vocab: n("vocab_size"),
            hidden: n("hidden_size"),
            ffn: n("intermediate_size"),
            layers: n("num_layers"),
            heads: n("num_heads"),
            kv_heads: n("num_kv_heads"),
            context: n("max_position"),
            rope_theta: model["rope_theta"].as_f64().unwrap() as f32,
            eps: model["rms_norm_eps"].as_f64().unwrap() as f32,
        }
    }
}

const VOCAB: usize = 264;
const CONTEXT: usize = 4096;
/// `<|endoftext|>`, after the 256 byte tokens.
const EOS: u32 = 256;

/// GPT-2's byte → printable character map, which byte-level BPE vocabularies are spelt in.
fn byte_chars() -> Vec<char> {
    let mut bytes: Vec<u32> = (u32::from(b'!')..=u32::from(b'~'))
        .chain(0xA1..=0xAC)
        .chain(0xAE..=0xFF)
        .collect();
    let mut chars = bytes.clone();
    let mut n = 0;
    for b in 0..256 {
        if !bytes.contains(&b) {
            bytes.push(b);
            chars.push(256 + n);
            n += 1;
        }
    }
    let mut out = vec!['\0'; 256];
    for (b, c) in bytes.iter().zip(&chars) {
        out[*b as usize] = char::from_u32(*c).unwrap();
    }
    out
}

/// The tokens: every byte, `<|endoftext|>`, one merge ("Ġ" "t": " t"), then tokens no text
/// spells up to `vocab`.
fn tokens(vocab: usize) -> Vec<String> {
    let mut t: Vec<String> = byte_chars().into_iter().map(String::from).collect();
    t.push("<|endoftext|>".into());
    t.push("Ġt".into());
    let spelt = t.len();
    t.extend((spelt..vocab).map(|i| format!("<unused{i}>")));
    t
}

/// Deterministic weights near N(0, 0.05²), the embeddings N(0, 0.5²) so that the tied head can
/// peak (norm weights 1), by Hugging Face name and shape.
fn weights(shape: Shape) -> Vec<(String, Vec<usize>)> {
    let Shape {
        vocab,
        hidden,
        ffn,
        layers,
        heads,
        kv_heads,
        ..
    } = shape;
    let kv = kv_heads * hidden / heads;
    let mut w = vec![("model.embed_tokens.weight".to_string(), vec![vocab, hidden])];
    for l in 0..layers {
        let p = format!("model.layers.{l}.");
        for (name, shape) in [
            ("input_layernorm.weight", vec![hidden]),
            ("post_attention_layernorm.weight", vec![hidden]),
            ("self_attn.q_proj.weight", vec![hidden, hidden]),
            ("self_attn.k_proj.weight", vec![kv, hidden]),
            ("self_attn.v_proj.weight", vec![kv, hidden]),
            ("self_attn.o_proj.weight", vec![hidden, hidden]),
            ("mlp.gate_proj.weight", vec![ffn, hidden]),
            ("mlp.up_proj.weight", vec![ffn, hidden]),
            ("mlp.down_proj.weight", vec![hidden, ffn]),
        ] {
            w.push((format!("{p}{name}"), shape));
        }
    }
    w.push(("model.norm.weight".into(), vec![hidden]));
    w
}

fn tensors(shape: Shape, seed: u64) -> Vec<(String, Tensor)> {
    let mut state = seed;
    let mut next = move || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        // Sum of four uniforms: mean 2, variance 1/3.
        (0..4)
            .map(|k| ((state >> (16 * k)) & 0xffff) as f32 / 65536.0)
            .sum::<f32>()
    };
    weights(shape)
        .into_iter()
        .map(|(name, shape)| {
            let n: usize = shape.iter().product();
            let std = if name.contains("embed") { 0.5 } else { 0.05 };
            let values: Vec<f32> = if name.contains("norm") {
                vec![1.0; n]
            } else {
                (0..n).map(|_| (next() - 2.0) * std * 3f32.sqrt()).collect()
            };
            (name, Tensor::from_vec(values, shape, &Device::Cpu).unwrap())
        })
        .collect()
}

fn write_hf(dir: &Path, seed: u64) {
    std::fs::create_dir_all(dir).unwrap();
    let map: HashMap<String, Tensor> = tensors(TINY, seed).into_iter().collect();
    candle_core::safetensors::save(&map, dir.join("model.safetensors")).unwrap();
    let config = serde_json::json!({
        "model_type": "llama", "vocab_size": VOCAB, "hidden_size": HIDDEN,
        "intermediate_size": FFN, "num_hidden_layers": LAYERS, "num_attention_heads": TINY.heads,
        "num_key_value_heads": TINY.kv_heads, "rope_theta": 10000.0, "rms_norm_eps": 1e-5,
        "max_position_embeddings": CONTEXT, "tie_word_embeddings": true, "eos_token_id": EOS,
    });
    std::fs::write(dir.join("config.json"), config.to_string()).unwrap();
    let vocab: serde_json::Map<String, serde_json::Value> = tokens(VOCAB)
        .into_iter()
        .enumerate()
        .map(|(i, t)| (t, i.into()))
        .collect();
    let byte_level = serde_json::json!({"type": "ByteLevel", "add_prefix_space": false,
        "trim_offsets": true, "use_regex": true});
    let tokenizer = serde_json::json!({
        "version": "1.0", "truncation": null, "padding": null,
        "added_tokens": [{"id": EOS, "content": "<|endoftext|>", "single_word": false,
            "lstrip": false, "rstrip": false, "normalized": false, "special": true}],
        "normalizer": null, "pre_tokenizer": byte_level, "post_processor": null,
        "decoder": byte_level,
        "model": {"type": "BPE", "dropout": null, "unk_token": null,
            "continuing_subword_prefix": null, "end_of_word_suffix": null, "fuse_unk": false,
            "byte_fallback": false, "vocab": vocab, "merges": ["Ġ t"]},
    });
    std::fs::write(dir.join("tokenizer.json"), tokenizer.to_string()).unwrap();
}

/// The same kind of model as a GGUF file, with llama.cpp's names and metadata; its matrices in
/// `matrices` (norms stay f32, as llama.cpp writes them).
fn write_gguf(path: &Path, shape: Shape, matrices: GgmlDType, seed: u64) {
    let gguf_name = |hf: &str| -> String {
        let fixed = [
            ("model.embed_tokens.weight", "token_embd.weight"),
            ("model.norm.weight", "output_norm.weight"),
        ];
        if let Some((_, g)) = fixed.iter().find(|(h, _)| *h == hf) {
            return g.to_string();
        }
        let rest = hf.strip_prefix("model.layers.").unwrap();
        let (layer, rest) = rest.split_once('.').unwrap();
        let module = [
            ("input_layernorm.", "attn_norm."),
            ("post_attention_layernorm.", "ffn_norm."),
            ("self_attn.q_proj.", "attn_q."),
            ("self_attn.k_proj.", "attn_k."),
            ("self_attn.v_proj.", "attn_v."),
            ("self_attn.o_proj.", "attn_output."),
            ("mlp.gate_proj.", "ffn_gate."),
            ("mlp.up_proj.", "ffn_up."),
            ("mlp.down_proj.", "ffn_down."),
        ]
        .iter()
        .find_map(|(h, g)| rest.strip_prefix(h).map(|tail| format!("{g}{tail}")))
        .unwrap();
        format!("blk.{layer}.{module}")
    };
    let quantized: Vec<(String, QTensor)> = tensors(shape, seed)
        .into_iter()
        .map(|(n, t)| {
            let dtype = if n.contains("norm") {
                GgmlDType::F32
            } else {
                matrices
            };
            (gguf_name(&n), QTensor::quantize(&t, dtype).unwrap())
        })
        .collect();
    use gguf_file::Value as V;
    let strings = |v: Vec<String>| V::Array(v.into_iter().map(V::String).collect());
    let metadata: Vec<(&str, V)> = vec![
        ("general.architecture", V::String("llama".into())),
        ("llama.embedding_length", V::U32(shape.hidden as u32)),
        ("llama.feed_forward_length", V::U32(shape.ffn as u32)),
        ("llama.block_count", V::U32(shape.layers as u32)),
        ("llama.attention.head_count", V::U32(shape.heads as u32)),
        (
            "llama.attention.head_count_kv",
            V::U32(shape.kv_heads as u32),
        ),
        ("llama.attention.layer_norm_rms_epsilon", V::F32(shape.eps)),
        ("llama.context_length", V::U32(shape.context as u32)),
        ("llama.rope.freq_base", V::F32(shape.rope_theta)),
        ("tokenizer.ggml.model", V::String("gpt2".into())),
        ("tokenizer.ggml.tokens", strings(tokens(shape.vocab))),
        ("tokenizer.ggml.merges", strings(vec!["Ġ t".into()])),
        ("tokenizer.ggml.eos_token_id", V::U32(EOS)),
    ];
    let metadata: Vec<(&str, &V)> = metadata.iter().map(|(k, v)| (*k, v)).collect();
    let tensors: Vec<(&str, &QTensor)> = quantized.iter().map(|(n, t)| (n.as_str(), t)).collect();
    let mut file = std::fs::File::create(path).unwrap();
    gguf_file::write(&mut file, &metadata, &tensors).unwrap();
}

fn sha256sum(path: &Path) -> String {
    let out = Command::new("sha256sum").arg(path).output().unwrap();
    String::from_utf8(out.stdout).unwrap()[..64].to_string()
}

fn train(extra: &[&str], out: &Path) -> Output {
    scene_llm()
        .args(["train", "--limit", "2", "--batch", "2", "--data"])
        .arg(agent::data::default_trajectories())
        .args(extra)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// Mean training loss over the first and the last `n` steps of `loss.csv`.
fn loss_ends(ckpt: &Path, n: usize) -> (f64, f64) {
    let text = std::fs::read_to_string(ckpt.join("loss.csv")).unwrap();
    let losses: Vec<f64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    assert!(losses.len() >= 2 * n, "{losses:?}");
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    (mean(&losses[..n]), mean(&losses[losses.len() - n..]))
}

fn plan(ckpt: &Path, report: &Path) -> Output {
    scene_llm()
        .args(["plan", "--episodes", "2", "--checkpoint"])
        .arg(ckpt)
        .arg("--json")
        .arg(report)
        .output()
        .unwrap()
}

#[test]
fn a_hugging_face_llama_trains_with_lora_then_plans_and_evaluates() {
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().join("llama");
    write_hf(&base, 1);
    let weights_before = std::fs::read(base.join("model.safetensors")).unwrap();
    let spec = format!("hf:{}", base.display());

    // Stage 1: the projection only. The checkpoint names the base and copies nothing of it.
    let s1 = dir.path().join("s1");
    ok(&train(
        &["--backbone", &spec, "--stage", "1", "--steps", "2"],
        &s1,
    ));
    let state = json(&step_folder(&s1).join("state.json"));
    assert_eq!(state["backbone"]["kind"], "hf");
    assert_eq!(
        state["backbone"]["path"],
        std::fs::canonicalize(&base).unwrap().display().to_string()
    );
    for file in ["model.safetensors", "config.json", "tokenizer.json"] {
        assert_eq!(
            state["backbone"]["files"][file].as_str().unwrap(),
            sha256sum(&base.join(file)),
            "{file}"
        );
    }
    for absent in ["llm.safetensors", "tokenizer.json"] {
        assert!(!step_folder(&s1).join(absent).exists(), "{absent}");
    }
    assert_eq!(
        std::fs::read(base.join("model.safetensors")).unwrap(),
        weights_before
    );

    // Stage 2 with LoRA from the stage-1 weights lowers the loss on a small set.
    let s2 = dir.path().join("s2");
    ok(&train(
        &[
            "--init",
            s1.to_str().unwrap(),
            "--stage",
            "2",
            "--steps",
            "24",
            "--lr",
            "1e-2",
            "--lora-rank",
            "4",
            "--lora-alpha",
            "8",
            "--lora-targets",
            "q_proj,v_proj,up_proj",
        ],
        &s2,
    ));
    let (first, last) = loss_ends(&s2, 4);
    assert!(last < first * 0.8, "loss {first} → {last}");
    let at = step_folder(&s2);
    let peft = json(&at.join("adapter/adapter_config.json"));
    assert_eq!(
        (&peft["peft_type"], &peft["r"], &peft["lora_alpha"]),
        (&"LORA".into(), &4.into(), &8.0.into())
    );
    assert_eq!(
        peft["target_modules"],
        serde_json::json!(["q_proj", "v_proj", "up_proj"])
    );
    let adapter =
        candle_core::safetensors::load(at.join("adapter/adapter_model.safetensors"), &Device::Cpu)
            .unwrap();
    assert_eq!(adapter.len(), LAYERS * 3 * 2);
    let a = &adapter["base_model.model.model.layers.1.mlp.up_proj.lora_A.weight"];
    let b = &adapter["base_model.model.model.layers.1.mlp.up_proj.lora_B.weight"];
    assert_eq!((a.dims(), b.dims()), (&[4, HIDDEN][..], &[FFN, 4][..]));
    assert!(!at.join("llm.safetensors").exists());
    assert_eq!(
        std::fs::read(base.join("model.safetensors")).unwrap(),
        weights_before
    );

    // Reloaded, the adapter merged into the base scores as the adapter beside it does.
    let ex = Example {
        features: vec![0.25; 3 * state["feature_dim"].as_u64().unwrap() as usize],
        goal: Vec::new(),
        prompt: "Task: put a mug in the sink. Next-step:".into(),
        answer: "PickupObject mug.".into(),
        follow: Vec::new(),
    };
    let loss = |t: &Trainer| t.loss(&ex).unwrap().to_scalar::<f32>().unwrap();
    let resumed = Trainer::resume(&s2, None).unwrap();
    let model = || SceneLlmModel::load(&s2).unwrap();
    let (unmerged, merged) = (model(), model().merged().unwrap());
    assert_eq!(unmerged.llama.adapted(), 2 * 3);
    assert_eq!(merged.llama.adapted(), 0);
    let schedule = resumed.schedule().clone();
    let unmerged = Trainer::on(unmerged, schedule.clone());
    let merged = Trainer::on(merged, schedule);
    assert!(
        (loss(&unmerged) - loss(&merged)).abs() < 1e-4,
        "{} vs {}",
        loss(&unmerged),
        loss(&merged)
    );
    assert_eq!(loss(&resumed), loss(&unmerged));

    // plan and eval read the backbone from the checkpoint.
    let report = dir.path().join("plan.json");
    ok(&plan(&s2, &report));
    assert_eq!(json(&report)["episodes"], 2);
    let results = dir.path().join("results.jsonl");
    let eval_json = dir.path().join("eval.json");
    let run = scene_llm()
        .args(["eval", "--episodes", "1", "--workers", "1", "--checkpoint"])
        .arg(&s2)
        .arg("--results")
        .arg(&results)
        .arg("--json")
        .arg(&eval_json)
        .output()
        .unwrap();
    ok(&run);
    assert_eq!(json(&eval_json)["episodes"], 1);

    // Resuming on another backbone, or a base whose bytes changed, is refused by name.
    let run = train(&["--backbone", "tiny", "--steps", "26"], &s2);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && stderr.contains("is built on hf:"),
        "{stderr}"
    );
    write_hf(&base, 2);
    let run = plan(&s2, &report);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success()
            && stderr.contains("state.json")
            && stderr.contains("model.safetensors")
            && stderr.contains("SHA-256"),
        "{stderr}"
    );
}

#[test]
fn a_gguf_llama_trains_with_lora_and_plans() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("tiny-llama.gguf");
    write_gguf(&file, TINY, GgmlDType::F32, 3);
    let ckpt = dir.path().join("ckpt");
    ok(&train(
        &[
            "--backbone",
            &format!("gguf:{}", file.display()),
            "--steps",
            "3",
            "--lora-rank",
            "2",
        ],
        &ckpt,
    ));
    let state = json(&step_folder(&ckpt).join("state.json"));
    assert_eq!(state["backbone"]["kind"], "gguf");
    assert_eq!(
        state["backbone"]["files"]["tiny-llama.gguf"]
            .as_str()
            .unwrap(),
        sha256sum(&file)
    );
    assert_eq!(state["model"]["rope_interleaved"], true);
    assert_eq!(state["lora"]["rank"], 2);
    let report = dir.path().join("plan.json");
    ok(&plan(&ckpt, &report));
    assert_eq!(json(&report)["episodes"], 2);
    // Stage 1 chooses no adapter: LoRA is what stage 2 trains.
    let run = train(
        &[
            "--backbone",
            &format!("gguf:{}", file.display()),
            "--stage",
            "1",
            "--lora-rank",
            "2",
        ],
        &dir.path().join("s1"),
    );
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && stderr.contains("stage 1 trains the projection only"),
        "{stderr}"
    );
}

/// Copy a folder's files and subfolders, leaving out `skip`.
fn copy_tree(from: &Path, to: &Path, skip: &str) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let name = entry.file_name();
        if name == skip {
            continue;
        }
        if entry.file_type().unwrap().is_dir() {
            copy_tree(&entry.path(), &to.join(&name), skip);
        } else {
            std::fs::copy(entry.path(), to.join(&name)).unwrap();
        }
    }
}

/// The bundled SmolLM2 checkpoint (data/smollm2: projection, adapter, goal parser, "I saw"
/// draft) where its base is absent, as on a fresh clone: loading names the file to fetch. On a
/// random Llama of the config its state.json records (SmolLM2-135M's, 135 M weights in q8_0),
/// put where the bundle names its base with that file's digest, every tensor loads into its
/// shape and the checkpoint plans.
#[test]
fn the_bundled_smollm2_checkpoint_runs_on_a_random_llama_of_its_shapes() {
    let bundle = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/smollm2");
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("smollm2");
    copy_tree(&bundle, &ckpt, "base");
    let state_path = ckpt.join("state.json");
    let mut state = json(&state_path);
    assert_eq!(state["backbone"]["kind"], "gguf");
    let rel = state["backbone"]["path"].as_str().unwrap().to_string();
    assert!(rel.starts_with("base/"), "{rel}");
    let report = dir.path().join("plan.json");

    let run = plan(&ckpt, &report);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && stderr.contains(&rel) && stderr.contains("fetch_base.sh"),
        "{stderr}"
    );

    let shape = Shape::of_checkpoint(&state["model"]);
    assert_eq!(
        (shape.hidden, shape.layers, shape.heads, shape.kv_heads),
        (576, 30, 9, 3)
    );
    let base = ckpt.join(&rel);
    std::fs::create_dir_all(base.parent().unwrap()).unwrap();
    write_gguf(&base, shape, GgmlDType::Q8_0, 5);
    let file = base.file_name().unwrap().to_str().unwrap().to_string();
    state["backbone"]["files"][&file] = sha256sum(&base).into();
    std::fs::write(&state_path, state.to_string()).unwrap();

    // One episode, from the simulator's "I saw": random weights would write the longest one
    // there is. Trained without a goal parser, it keeps to the bundled tiny model's when
    // asked: the report records it, and the parser reads the goal (`--verbose` prints it).
    let tiny = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/model");
    let run = scene_llm()
        .args(["plan", "--episodes", "1", "--true-description", "--verbose"])
        .arg("--checkpoint")
        .arg(&ckpt)
        .arg("--goal-parser-from")
        .arg(&tiny)
        .arg("--json")
        .arg(&report)
        .output()
        .unwrap();
    ok(&run);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("  goal parse: "), "{stdout}");
    let written = json(&report);
    assert_eq!(written["episodes"], 1);
    assert_eq!(written["goal_constraint"], true);
    assert_eq!(
        written["goal_parser_from"],
        std::fs::canonicalize(&tiny).unwrap().display().to_string()
    );
}

/// `--goal-parser-from` names a folder without a parser, and a checkpoint that reads goals
/// with its own encoder refuses another's parser.
#[test]
fn a_borrowed_goal_parser_is_refused_where_it_cannot_apply() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let run = scene_llm()
        .args(["plan", "--episodes", "1", "--checkpoint"])
        .arg(repo.join("data/model"))
        .arg("--goal-parser-from")
        .arg(repo.join("data/smollm2"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success()
            && stderr.contains("data/smollm2")
            && stderr.contains("no goal parser"),
        "{stderr}"
    );
    let run = scene_llm()
        .args(["plan", "--episodes", "1", "--goal-parser-from"])
        .arg(repo.join("data/model"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && stderr.contains("its own encoder and parser"),
        "{stderr}"
    );
}
