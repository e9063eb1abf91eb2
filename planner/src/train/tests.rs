use super::*;
use crate::checkpoint::LATEST;
use crate::model::SceneLlmModel;
use crate::tokens::TokenRecipe;

/// The model card's fields stay at the top level of `state.json`: the bundled checkpoint's
/// file reads into a card, and writes back with the same fields (and its backbone, which
/// files from before backbones were recorded leave out) that read back as the same state.
#[test]
fn the_model_card_sits_at_the_top_level_of_state_json() {
    let dir = crate::checkpoint::files(&envs::bundled::MODEL.require().unwrap()).unwrap();
    let text = std::fs::read_to_string(dir.join("state.json")).unwrap();
    let state: TrainState = serde_json::from_str(&text).unwrap();
    assert!(
        state.card.goal_dim > 0 && state.card.goal_parse,
        "{state:?}"
    );
    let written = serde_json::to_string_pretty(&state).unwrap();
    let keys = |json: &str| -> Vec<String> {
        let v: serde_json::Value = serde_json::from_str(json).unwrap();
        let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
        k.sort();
        k
    };
    let mut expected = keys(&text);
    expected.push("backbone".into());
    expected.sort();
    assert_eq!(keys(&written), expected);
    assert_eq!(serde_json::from_str::<TrainState>(&written).unwrap(), state);
}

#[test]
fn a_state_that_names_no_token_recipe_read_the_coarse_tokens() {
    let state = r#"{"step": 3, "model": {"vocab_size": 10, "hidden_size": 8,
        "intermediate_size": 16, "num_layers": 1, "num_heads": 2, "num_kv_heads": 1,
        "rope_theta": 10000.0, "rms_norm_eps": 1e-5, "max_position": 64,
        "tie_embeddings": true, "rope_interleaved": false}, "feature_dim": 7,
        "train": {"stage": "Two", "learning_rate": 0.001, "warmup_steps": 1,
        "total_steps": 3, "clip_norm": 1.0, "weight_decay": 0.01}}"#;
    let s: TrainState = serde_json::from_str(state).unwrap();
    assert_eq!(s.card.tokens, TokenRecipe::COARSE);
    assert_eq!((s.card.tokens.resolution_m, s.step), (0.5, 3));
    let back: TrainState = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
    assert_eq!(back, s);
}

fn examples() -> Vec<Example> {
    let ex = |p: &str, a: &str| Example {
        features: vec![0.5; 2 * 6],
        goal: Vec::new(),
        prompt: p.into(),
        answer: a.into(),
        follow: Vec::new(),
    };
    vec![
        ex(
            "task : chill the apple . next - step :",
            "openobject fridge",
        ),
        ex(
            "task : heat the mug . next - step :",
            "openobject microwave",
        ),
        ex(
            "task : wash the plate . next - step :",
            "putobject plate sink",
        ),
    ]
}

fn trainer(stage: Stage) -> Trainer {
    let corpus: Vec<String> = examples()
        .iter()
        .map(|e| format!("{} {}", e.prompt, e.answer))
        .collect();
    let tok = vocab::word_level_tokenizer(corpus.iter().map(String::as_str), 1).unwrap();
    let mut cfg = LlamaConfig::tiny(tok.get_vocab_size(true));
    (
        cfg.hidden_size,
        cfg.intermediate_size,
        cfg.num_layers,
        cfg.num_heads,
        cfg.num_kv_heads,
    ) = (32, 64, 2, 4, 2);
    let train = TrainConfig {
        stage,
        learning_rate: 1e-2,
        warmup_steps: 3,
        total_steps: 40,
        clip_norm: 1.0,
        weight_decay: 0.0,
    };
    Trainer::new(cfg, 6, tok, train, 42).unwrap()
}

#[test]
fn the_schedule_warms_up_then_decays() {
    let c = TrainConfig {
        stage: Stage::One,
        learning_rate: 1.0,
        warmup_steps: 4,
        total_steps: 104,
        clip_norm: 1.0,
        weight_decay: 0.0,
    };
    assert_eq!(c.learning_rate_at(0), 0.25);
    assert_eq!(c.learning_rate_at(3), 1.0);
    assert!((c.learning_rate_at(4) - 1.0).abs() < 1e-12);
    assert!(
        (c.learning_rate_at(54) - 0.55).abs() < 1e-9,
        "half way: 0.1 + 0.9·0.5"
    );
    assert!((c.learning_rate_at(104) - 0.1).abs() < 1e-12);
}

#[test]
fn a_padded_batch_scores_each_example_as_alone() {
    let t = trainer(Stage::Two);
    let data = examples();
    // Token counts of each answer (+ end token), to weight the per-example means.
    let weight = |e: &Example| {
        (vocab::encode(t.model().tokenizer(), &e.answer)
            .unwrap()
            .len()
            + 1) as f64
    };
    let (mut sum, mut n) = (0.0, 0.0);
    for e in &data {
        let l = f64::from(t.loss(e).unwrap().to_scalar::<f32>().unwrap());
        sum += l * weight(e);
        n += weight(e);
    }
    let batched = f64::from(t.batch_loss(&data).unwrap().to_scalar::<f32>().unwrap());
    assert!((batched - sum / n).abs() < 1e-5, "{batched} vs {}", sum / n);
}

#[test]
fn a_segmented_sequence_supervises_exactly_its_answers() {
    let t = trainer(Stage::Two);
    let ex = |p: &str, a: &str, follow: &[(&str, &str)]| Example {
        features: vec![0.5; 2 * 6],
        goal: Vec::new(),
        prompt: p.into(),
        answer: a.into(),
        follow: follow
            .iter()
            .map(|(q, a)| (q.to_string(), a.to_string()))
            .collect(),
    };
    let (p, a1, q, a2) = (
        "task : chill the apple .",
        "openobject fridge",
        "next - step :",
        "putobject plate sink",
    );
    // Mean loss × supervised tokens (answer words + the end token) = summed loss.
    let sum = |e: &Example, n: usize| {
        f64::from(t.loss(e).unwrap().to_scalar::<f32>().unwrap()) * n as f64
    };
    let segmented = sum(&ex(p, a1, &[(q, a2)]), 2 + 3 + 1);
    // The same text with the question supervised too, minus the question's own share
    // (worked out from two sequences that differ only in whether it is supervised).
    let all = sum(&ex(p, &format!("{a1} {q} {a2}"), &[]), 2 + 4 + 3 + 1);
    let from_q = sum(
        &ex(&format!("{p} {a1}"), &format!("{q} {a2}"), &[]),
        4 + 3 + 1,
    );
    let after_q = sum(&ex(&format!("{p} {a1} {q}"), a2, &[]), 3 + 1);
    let question = from_q - after_q;
    assert!(
        (segmented - (all - question)).abs() < 1e-4,
        "{segmented} vs {}",
        all - question
    );
}

#[test]
fn stage_two_memorises_a_small_set() {
    let mut t = trainer(Stage::Two);
    let data = examples();
    let first = t.step(&data).unwrap();
    let mut last = first;
    for _ in 0..39 {
        last = t.step(&data).unwrap();
    }
    assert!(last < first * 0.2, "loss {first} → {last}");
}

#[test]
fn stage_one_moves_only_the_projection() {
    let mut t = trainer(Stage::One);
    let before = t.model().parameters().unwrap();
    for _ in 0..3 {
        t.step(&examples()).unwrap();
    }
    let after = t.model().parameters().unwrap();
    for ((name, a), (_, b)) in before.iter().zip(&after) {
        if name.starts_with("llm.") {
            assert_eq!(a, b, "{name} changed in stage 1");
        }
    }
    let moved = before
        .iter()
        .zip(&after)
        .any(|((n, a), (_, b))| n.starts_with("projector.fc1") && a != b);
    assert!(moved, "the projection did not train");
}

#[test]
fn a_resumed_run_equals_an_uninterrupted_one() {
    let dir = std::env::temp_dir().join(format!("resume-{}", std::process::id()));
    let data = examples();
    let mut straight = trainer(Stage::Two);
    for _ in 0..6 {
        straight.step(&data).unwrap();
    }
    let mut first = trainer(Stage::Two);
    for _ in 0..3 {
        first.step(&data).unwrap();
    }
    first.save(&dir).unwrap();
    let mut resumed = Trainer::resume(&dir, None).unwrap();
    assert_eq!(resumed.step_count(), 3);
    for _ in 0..3 {
        resumed.step(&data).unwrap();
    }
    assert_eq!(
        straight.model().parameters().unwrap(),
        resumed.model().parameters().unwrap()
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The set `latest` names is what loads: a save cut short (a step folder without the
/// switch) leaves the previous set in force, and two sets are kept.
#[test]
fn a_checkpoint_is_a_set_switched_whole() {
    let dir = tempfile::tempdir().unwrap();
    let data = examples();
    let mut t = trainer(Stage::Two);
    for _ in 0..3 {
        t.step(&data).unwrap();
        t.save(dir.path()).unwrap();
    }
    let names = |d: &Path| {
        let mut n: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        n.sort();
        n
    };
    assert_eq!(
        names(dir.path()),
        ["latest", "step-0000002", "step-0000003"]
    );
    let at3 = t.model().parameters().unwrap();
    // A kill during the save of step 4: its folder is half written, `latest` unchanged.
    t.step(&data).unwrap();
    let torn = dir.path().join("step-0000004");
    std::fs::create_dir(&torn).unwrap();
    std::fs::write(torn.join("state.json"), "{\"step\": 4").unwrap();
    let back = Trainer::resume(dir.path(), None).unwrap();
    assert_eq!(back.step_count(), 3);
    assert_eq!(back.model().parameters().unwrap(), at3);
    // Saving step 4 again replaces the torn folder.
    t.save(dir.path()).unwrap();
    assert_eq!(Trainer::resume(dir.path(), None).unwrap().step_count(), 4);
    std::fs::write(dir.path().join(LATEST), "../elsewhere").unwrap();
    let err = Trainer::resume(dir.path(), None).err().unwrap().to_string();
    assert!(err.contains("latest") && err.contains("elsewhere"), "{err}");
}

/// Sizes that once divided by zero or aborted on allocation are refused by field, before
/// any weight is read.
#[test]
fn a_state_with_impossible_sizes_is_refused_by_field() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = trainer(Stage::Two);
    t.step(&examples()).unwrap();
    t.save(dir.path()).unwrap();
    let at = crate::checkpoint::files(dir.path())
        .unwrap()
        .join("state.json");
    let good: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&at).unwrap()).unwrap();
    for (field, value, says) in [
        ("num_heads", 0u64, "num_heads is 0"),
        ("num_kv_heads", 3, "num_kv_heads 3"),
        ("hidden_size", 1 << 40, "hidden_size is"),
        ("vocab_size", 0, "vocab_size is 0"),
        ("feature_dim", 0, "feature_dim is 0"),
    ] {
        let mut bad = good.clone();
        if field == "feature_dim" {
            bad[field] = value.into();
        } else {
            bad["model"][field] = value.into();
        }
        std::fs::write(&at, bad.to_string()).unwrap();
        let err = SceneLlmModel::load(dir.path()).err().unwrap().to_string();
        assert!(
            err.contains("state.json") && err.contains(says),
            "{field}: {err}"
        );
    }
}

/// The validation loss weighs each batch by its examples: in batches of one it is the mean of
/// each example's loss, and it takes no step.
#[test]
fn the_validation_loss_is_the_mean_over_its_examples() {
    let t = trainer(Stage::Two);
    let ex = examples();
    let each: Vec<f32> = ex
        .iter()
        .map(|e| {
            t.batch_loss(std::slice::from_ref(e))
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        })
        .collect();
    let want = each.iter().sum::<f32>() / each.len() as f32;
    let got = t.mean_loss(&ex, 1).unwrap();
    assert!((got - want).abs() < 1e-5, "{got} against {want}");
    // Batches of two and one: (mean of the first two) · 2 + the third, over three.
    let pair = t.batch_loss(&ex[..2]).unwrap().to_scalar::<f32>().unwrap();
    let got = t.mean_loss(&ex, 2).unwrap();
    assert!((got - (pair * 2.0 + each[2]) / 3.0).abs() < 1e-5);
    assert_eq!(t.step_count(), 0);
}

/// Passing a batch in parts changes memory only: one step on three examples in passes of one
/// gives the loss and the weights of one pass over all three.
#[test]
fn a_step_in_parts_equals_one_pass_over_the_batch() {
    let ex = examples();
    let mut whole = trainer(Stage::Two);
    let mut parts = trainer(Stage::Two);
    parts.set_micro_batch(Some(1));
    for _ in 0..3 {
        let (a, b) = (whole.step(&ex).unwrap(), parts.step(&ex).unwrap());
        assert!((a - b).abs() < 1e-5, "loss {a} against {b}");
    }
    let weights = |t: &Trainer| -> Vec<f32> {
        t.model()
            .trainable(true)
            .iter()
            .flat_map(|(_, v)| {
                v.as_tensor()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap()
            })
            .collect()
    };
    let (a, b) = (weights(&whole), weights(&parts));
    let d = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(d < 1e-5, "weights differ by {d}");
    // And the step moved them.
    let fresh = weights(&trainer(Stage::Two));
    assert!(fresh.iter().zip(&a).any(|(x, y)| (x - y).abs() > 1e-4));
}
