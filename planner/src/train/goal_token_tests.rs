use super::*;
use crate::model::SceneLlmModel;

fn trainer() -> Trainer {
    let words = [
        "next",
        "-",
        "step",
        ":",
        "openobject",
        "fridge",
        "microwave",
        ".",
    ];
    let tokenizer = vocab::word_level_tokenizer(words, 1).unwrap();
    let model = LlamaConfig {
        vocab_size: tokenizer.get_vocab_size(true),
        hidden_size: 16,
        intermediate_size: 32,
        num_layers: 1,
        num_heads: 2,
        num_kv_heads: 1,
        rope_theta: 10000.0,
        rms_norm_eps: 1e-5,
        max_position: 64,
        tie_embeddings: true,
        rope_interleaved: false,
    };
    let config = TrainConfig {
        stage: Stage::Two,
        learning_rate: 3e-2,
        warmup_steps: 1,
        total_steps: 100,
        clip_norm: 1.0,
        weight_decay: 0.0,
    };
    let mut t = Trainer::new(model, 6, tokenizer, config, 7).unwrap();
    t.model_mut().enable_goal_tokens(4, 7).unwrap();
    t
}

/// Two sequences with the same words whose answers differ only by their goal tokens.
fn examples() -> Vec<Example> {
    let ex = |goal: [f32; 8], a: &str| Example {
        features: Vec::new(),
        goal: goal.to_vec(),
        prompt: "next - step :".into(),
        answer: a.into(),
        follow: Vec::new(),
    };
    vec![
        ex([1., 0., 0., 0., 0., 1., 0., 0.], "openobject fridge"),
        ex([0., 0., 1., 0., 0., 0., 0., 1.], "openobject microwave"),
    ]
}

#[test]
fn the_answer_can_come_from_the_goal_tokens_alone() {
    let mut t = trainer();
    let first = t.step(&examples()).unwrap();
    let mut last = first;
    for _ in 0..99 {
        last = t.step(&examples()).unwrap();
    }
    // Without the goal tokens the best loss is ln 2 / 3 = 0.231 per token (one of three
    // tokens is a coin toss); reading them gets well below it.
    assert!(last < 0.05, "loss {first} → {last}");
}

#[test]
fn goal_projections_are_saved_and_read_back() {
    let mut t = trainer();
    t.step(&examples()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    t.save(dir.path()).unwrap();
    let back = Trainer::on(
        SceneLlmModel::load(dir.path()).unwrap(),
        t.schedule().clone(),
    );
    assert_eq!(back.card().goal_dim, 4);
    for ex in examples() {
        let (a, b) = (t.loss(&ex).unwrap(), back.loss(&ex).unwrap());
        assert_eq!(a.to_scalar::<f32>().unwrap(), b.to_scalar::<f32>().unwrap());
    }
    let names: Vec<String> = back
        .model()
        .parameters()
        .unwrap()
        .into_iter()
        .map(|p| p.0)
        .collect();
    assert!(names.iter().any(|n| n.starts_with("goal.fc1")), "{names:?}");
    // A model without goal tokens refuses a goal block instead of ignoring it.
    let mut plain = examples()[0].clone();
    let words = Trainer::new(
        back.card().model.clone(),
        6,
        back.model().tokenizer().clone(),
        back.schedule().clone(),
        1,
    )
    .unwrap();
    assert!(words.loss(&plain).is_err());
    plain.goal.clear();
    assert!(words.loss(&plain).is_ok());
}
