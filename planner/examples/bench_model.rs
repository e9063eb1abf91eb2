//! Model speed on this CPU: training tokens/s of the `tiny` backbone (stage 2, teacher forcing)
//! and planning-query latency — prefill of 128 projected scene tokens plus a 40-token prompt,
//! then 6 decoded tokens with the KV cache — for `tiny` and, given its GGUF, SmolLM2-135M; the
//! query first as before `planner::model::pin_thread_count`, then with it, then for `tiny` on
//! the row decoder, as `scene-llm` runs it.
//!
//! `cargo run --release -p planner --example bench_model -- [SmolLM2-135M-Instruct.Q4_1.gguf]`

use std::time::Instant;

use candle_core::{DType, Device, IndexOp, Tensor};
use candle_nn::{VarBuilder, VarMap};
use planner::model::gguf::GgufFile;
use planner::model::{Cache, Llama, LlamaConfig, Ops, Projector};
use planner::train::{Example, Stage, TrainConfig, Trainer};
use planner::vocab;

const SCENE_TOKENS: usize = 128;
const PROMPT_TOKENS: usize = 40;
const DECODE_TOKENS: usize = 6;
const FEATURES: usize = 390;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn planning_latency(name: &str, llama: &Llama, projector: &Projector) -> Res<()> {
    let dev = Device::Cpu;
    let vocab = llama.config().vocab_size as u32;
    let runs: Vec<(f64, f64)> = (0..5)
        .map(|_| {
            let features =
                Tensor::randn(0f32, 1.0, (SCENE_TOKENS, FEATURES), &dev).expect("features");
            let ids: Vec<u32> = (0..PROMPT_TOKENS as u32)
                .map(|i| (i * 7919 + 11) % vocab)
                .collect();
            let t = Instant::now();
            let scene = projector.scene_block(&features).expect("scene");
            let prompt = llama
                .embed_ids(
                    &Tensor::new(ids.as_slice(), &dev)
                        .expect("ids")
                        .unsqueeze(0)
                        .expect("b"),
                )
                .expect("embed");
            let x = Tensor::cat(&[&scene, &prompt.squeeze(0).expect("s")], 0)
                .expect("cat")
                .unsqueeze(0)
                .expect("b");
            let mut cache = Cache::default();
            let logits = llama
                .forward_embeds(&x, 0, Some(&mut cache), Ops::Fused)
                .expect("prefill");
            let prefill = t.elapsed().as_secs_f64();
            let mut next = logits
                .i((0, x.dims()[1] - 1))
                .expect("last")
                .argmax(0)
                .expect("argmax")
                .to_scalar::<u32>()
                .expect("id");
            let t = Instant::now();
            for k in 0..DECODE_TOKENS {
                let e = llama
                    .embed_ids(
                        &Tensor::new(&[next], &dev)
                            .expect("id")
                            .unsqueeze(0)
                            .expect("b"),
                    )
                    .expect("embed");
                let pos = x.dims()[1] + k;
                let l = llama
                    .forward_embeds(&e, pos, Some(&mut cache), Ops::Fused)
                    .expect("decode");
                next = l
                    .i((0, 0))
                    .expect("row")
                    .argmax(0)
                    .expect("argmax")
                    .to_scalar::<u32>()
                    .expect("id");
            }
            (prefill, t.elapsed().as_secs_f64())
        })
        .collect();
    report(name, &runs);
    Ok(())
}

fn report(name: &str, runs: &[(f64, f64)]) {
    let prefill = median(runs.iter().map(|r| r.0).collect());
    let decode = median(runs.iter().map(|r| r.1).collect());
    println!(
        "{name}: planning query prefill ({} positions) {:.1} ms, decode {DECODE_TOKENS} tokens {:.1} ms ({:.0} tokens/s), total {:.1} ms",
        SCENE_TOKENS + 2 + PROMPT_TOKENS,
        prefill * 1e3,
        decode * 1e3,
        DECODE_TOKENS as f64 / decode,
        (prefill + decode) * 1e3
    );
}

/// [`planning_latency`] on the row decoder (`planner::model::rows`), as `scene-llm` runs `tiny`.
fn planning_latency_rows(name: &str, llama: &Llama, projector: &Projector) -> Res<()> {
    let dev = Device::Cpu;
    let rows = llama.row_decoder()?;
    let vocab = llama.config().vocab_size as u32;
    let mut runs = Vec::new();
    for _ in 0..5 {
        let features = Tensor::randn(0f32, 1.0, (SCENE_TOKENS, FEATURES), &dev)?;
        let ids: Vec<u32> = (0..PROMPT_TOKENS as u32)
            .map(|i| (i * 7919 + 11) % vocab)
            .collect();
        let t = Instant::now();
        let mut x = projector
            .scene_block(&features)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        x.extend(rows.embed(&ids)?);
        let mut cache = planner::model::RowCache::default();
        let logits = rows.last_logits(&rows.forward(&x, &mut cache)?);
        let prefill = t.elapsed().as_secs_f64();
        let argmax = |l: &[f32]| {
            l.iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map_or(0, |(i, _)| i as u32)
        };
        let mut next = argmax(&logits);
        let t = Instant::now();
        for _ in 0..DECODE_TOKENS {
            let l = rows.last_logits(&rows.forward(&rows.embed(&[next])?, &mut cache)?);
            next = argmax(&l);
        }
        runs.push((prefill, t.elapsed().as_secs_f64()));
    }
    report(name, &runs);
    Ok(())
}

type Res<T> = Result<T, Box<dyn std::error::Error>>;

/// Mean seconds of `f` over `steps` runs after one warm-up.
fn time(steps: usize, f: &dyn Fn() -> Res<()>) -> Res<f64> {
    f()?;
    let t = Instant::now();
    for _ in 0..steps {
        f()?;
    }
    Ok(t.elapsed().as_secs_f64() / steps as f64)
}

/// Training throughput of `tiny` on a realistic planning pair (scene tokens + prompt +
/// answer), and forward + backward of one padded batch against one pass per example (the
/// trainer's first implementation, the baseline). Returns the trainer's model config and
/// schedule for the sections after it.
fn training(steps: usize) -> Res<(LlamaConfig, TrainConfig)> {
    let prompt = "task : put a chilled apple in the sink . completed steps : navigation fridge , openobject fridge . next - step :";
    let answer = "pickupobject apple";
    let tok = vocab::word_level_tokenizer([prompt, answer], 1)?;
    let cfg = LlamaConfig::tiny(tok.get_vocab_size(true).max(2000));
    let train = TrainConfig {
        stage: Stage::Two,
        learning_rate: 1e-3,
        warmup_steps: 10,
        total_steps: 1000,
        clip_norm: 1.0,
        weight_decay: 0.01,
    };
    let mut trainer = Trainer::new(cfg.clone(), FEATURES, tok.clone(), train.clone(), 1)?;
    let example = Example {
        features: vec![0.1; SCENE_TOKENS * FEATURES],
        goal: Vec::new(),
        prompt: prompt.into(),
        answer: answer.into(),
        follow: Vec::new(),
    };
    let tokens_per_example = SCENE_TOKENS
        + 2
        + vocab::encode(&tok, prompt)?.len()
        + vocab::encode(&tok, answer)?.len()
        + 1;
    let batch = vec![example; 16];
    trainer.step(&batch)?; // warm-up
    let t = Instant::now();
    for _ in 0..steps {
        trainer.step(&batch)?;
    }
    let seconds = t.elapsed().as_secs_f64();
    println!(
        "tiny ({} layers × {}): training {:.0} tokens/s (batch 16 × {tokens_per_example} positions, {:.0} ms/step)",
        cfg.num_layers,
        cfg.hidden_size,
        (steps * batch.len() * tokens_per_example) as f64 / seconds,
        seconds / steps as f64 * 1e3
    );
    let batched = time(steps, &|| {
        trainer.batch_loss(&batch)?.backward()?;
        Ok(())
    })?;
    let per_example = time(steps, &|| {
        let mut total = trainer.loss(&batch[0])?;
        for ex in &batch[1..] {
            total = (total + trainer.loss(ex)?)?;
        }
        (total / batch.len() as f64)?.backward()?;
        Ok(())
    })?;
    println!(
        "tiny forward+backward of 16 examples: batched {:.0} ms, one pass per example {:.0} ms ({:.2}× faster batched)",
        batched * 1e3,
        per_example * 1e3,
        per_example / batched
    );
    Ok((cfg, train))
}

/// A whole 10-step plan (then Stop) as one teacher-forced sequence against one query per step
/// (the trainer's data before, the baseline): the same 11 supervised steps, 16 plans a batch.
fn plans_as_sequences(steps: usize, train: TrainConfig) -> Res<()> {
    let steps_text = [
        "Navigation counter top",
        "PickupObject knife",
        "SliceObject apple",
        "Navigation fridge",
        "OpenObject fridge",
        "PutObject knife fridge",
        "CloseObject fridge",
        "Navigation counter top",
        "PickupObject apple sliced",
        "Navigation microwave",
        "Stop",
    ];
    let saw =
        "a counter top ahead, near; a fridge on the left, far; a microwave on the right, far; \
               a knife ahead, near; an apple ahead, near; a cabinet on the left, near";
    let goal = "Put a heated slice of apple in the microwave";
    let corpus: Vec<String> = steps_text
        .iter()
        .map(|s| s.to_string())
        .chain([planner::prompt::planning_query(saw, goal, &[]).after])
        .collect();
    let plan_tok = vocab::word_level_tokenizer(corpus.iter().map(String::as_str), 1)?;
    let plan_cfg = LlamaConfig::tiny(plan_tok.get_vocab_size(true).max(2000));
    let plan_trainer = Trainer::new(plan_cfg, FEATURES, plan_tok, train, 1)?;
    let features = vec![0.1; 64 * FEATURES];
    let sequence = Example {
        features: features.clone(),
        goal: Vec::new(),
        prompt: planner::prompt::planning_query(saw, goal, &[]).after,
        answer: format!("{}.", steps_text[0]),
        follow: steps_text[1..]
            .iter()
            .map(|s| (planner::prompt::NEXT_STEP.to_string(), format!("{s}.")))
            .collect(),
    };
    let done: Vec<String> = steps_text.iter().map(|s| s.to_string()).collect();
    let per_step: Vec<Example> = (0..steps_text.len())
        .map(|k| Example {
            features: features.clone(),
            goal: Vec::new(),
            prompt: planner::prompt::planning_query(saw, goal, &done[..k]).after,
            answer: steps_text[k].to_string(),
            follow: Vec::new(),
        })
        .collect();
    let sequences = vec![sequence; 16];
    let as_sequences = time(steps, &|| {
        plan_trainer.batch_loss(&sequences)?.backward()?;
        Ok(())
    })?;
    let as_queries = time(steps, &|| {
        for ex in &per_step {
            plan_trainer.batch_loss(&vec![ex.clone(); 16])?.backward()?;
        }
        Ok(())
    })?;
    println!(
        "tiny, 16 plans of 11 steps (64 scene tokens): one sequence per plan {:.0} ms, one query per step {:.0} ms ({:.2}× faster as sequences)",
        as_sequences * 1e3,
        as_queries * 1e3,
        as_queries / as_sequences
    );
    Ok(())
}

fn main() -> Res<()> {
    let dev = Device::Cpu;
    let steps = 5;
    let (cfg, train) = training(steps)?;
    plans_as_sequences(steps, train)?;

    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &dev);
    let llama = Llama::load(vb.pp("llm"), &cfg)?;
    let projector = Projector::new(vb.pp("proj"), FEATURES, cfg.hidden_size)?;
    let smollm = match std::env::args().nth(1) {
        Some(path) => {
            let mut gguf = GgufFile::open(path.as_ref())?;
            let llama = gguf.load_llama(&dev)?;
            let vm = VarMap::new();
            let projector = Projector::new(
                VarBuilder::from_varmap(&vm, DType::F32, &dev),
                FEATURES,
                llama.config().hidden_size,
            )?;
            Some((llama, projector))
        }
        None => None,
    };
    // The planning query as the figures before `pin_thread_count` measured it (candle counting
    // the cores at every matmul), then as `scene-llm` runs it. The sections above ran unpinned,
    // as their logged figures did. Nothing runs beside the main thread between two matmuls, so
    // setting the variable here races with no reader.
    let latency = |how: &str| -> Res<()> {
        planning_latency(&format!("tiny, {how}"), &llama, &projector)?;
        if let Some((llama, projector)) = &smollm {
            let name = format!("SmolLM2-135M (dequantised f32), {how}");
            planning_latency(&name, llama, projector)?;
        }
        Ok(())
    };
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        latency("cores counted per matmul")?;
    }
    planner::model::pin_thread_count();
    latency("thread count pinned")?;
    planning_latency_rows("tiny, row decoder", &llama, &projector)?;
    Ok(())
}
