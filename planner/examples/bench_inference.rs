//! SmolLM2-135M inference speed on this CPU by the weights decoding reads: prefill of a
//! 500-token prompt (f32: every format prefills in f32) and greedy decoding of 64 tokens with
//! the KV cache, for f32, q8_0, q4_1 and q4_0 (quantised from the dequantised GGUF weights),
//! with how many of the decoded tokens each format shares with f32. `scripts/bench_inference.sh`
//! runs it beside llama.cpp on the same file.
//!
//! Then the cost of a speculative pass of k tokens (`passes` as a second argument: that alone).
//!
//! `cargo run --release -p planner --example bench_inference -- SmolLM2-135M-Instruct.Q4_1.gguf`

use std::path::Path;
use std::time::Instant;

use candle_core::quantized::GgmlDType;
use candle_core::{Device, IndexOp, Tensor};
use planner::model::gguf::GgufFile;
use planner::model::{Cache, Llama, Ops, RowCache, RowDecoder, RowFormat};

const PROMPT_TOKENS: usize = 500;
const DECODE_TOKENS: usize = 64;
const RUNS: usize = 3;

/// A planning-like text, repeated to the prompt's length.
const TEXT: &str = "Task: put a chilled apple in the sink basin. I saw: an apple on the counter \
top ahead, near; a fridge on the left, far, closed; a sink basin on the right, near. Completed: \
GotoLocation countertop, PickupObject apple. Next-step:";

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn last_logits(llama: &Llama, x: &Tensor, pos: usize, cache: &mut Cache) -> Tensor {
    let n = x.dims()[1];
    let hidden = llama
        .forward_hidden(x, pos, Some(cache), Ops::Fused)
        .expect("forward");
    let last = hidden.i((0, n - 1)).expect("row").unsqueeze(0).expect("b");
    llama.logits(&last).expect("head").squeeze(0).expect("s")
}

/// (prefill s, decode s, decoded ids, first decode logits).
fn run(llama: &Llama, ids: &[u32]) -> (f64, f64, Vec<u32>, Vec<f32>) {
    let dev = Device::Cpu;
    let t = Instant::now();
    let input = Tensor::new(ids, &dev)
        .expect("ids")
        .unsqueeze(0)
        .expect("b");
    let mut cache = Cache::default();
    let mut logits = last_logits(
        llama,
        &llama.embed_ids(&input).expect("embed"),
        0,
        &mut cache,
    );
    let prefill = t.elapsed().as_secs_f64();
    let first = logits.to_vec1::<f32>().expect("logits");
    let t = Instant::now();
    let mut out = Vec::with_capacity(DECODE_TOKENS);
    for k in 0..DECODE_TOKENS {
        let next = logits
            .argmax(0)
            .expect("argmax")
            .to_scalar::<u32>()
            .expect("id");
        out.push(next);
        let x = llama
            .embed_ids(&Tensor::new(&[[next]], &dev).expect("id"))
            .expect("embed");
        logits = last_logits(llama, &x, ids.len() + k, &mut cache);
    }
    (prefill, t.elapsed().as_secs_f64(), out, first)
}

/// [`run`] on the row decoder (its own KV cache growing in place).
fn run_rows(rows: &RowDecoder, ids: &[u32]) -> (f64, f64, Vec<u32>, Vec<f32>) {
    let argmax = |l: &[f32]| {
        l.iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(i, _)| i as u32)
    };
    let t = Instant::now();
    let mut cache = RowCache::default();
    let hidden = rows
        .forward(&rows.embed(ids).expect("embed"), &mut cache)
        .expect("prefill");
    let mut logits = rows.last_logits(&hidden);
    let prefill = t.elapsed().as_secs_f64();
    let first = logits.clone();
    let t = Instant::now();
    let mut out = Vec::with_capacity(DECODE_TOKENS);
    for _ in 0..DECODE_TOKENS {
        let next = argmax(&logits);
        out.push(next);
        let hidden = rows
            .forward(&rows.embed(&[next]).expect("embed"), &mut cache)
            .expect("decode");
        logits = rows.last_logits(&hidden);
    }
    (prefill, t.elapsed().as_secs_f64(), out, first)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args()
        .nth(1)
        .ok_or("usage: bench_inference SmolLM2-135M-Instruct.Q4_1.gguf")?;
    let mut gguf = GgufFile::open(Path::new(&path))?;
    let (tokenizer, _) = gguf.tokenizer()?;
    let mut llama = gguf.load_llama(&Device::Cpu)?;
    let mut ids: Vec<u32> = Vec::new();
    while ids.len() < PROMPT_TOKENS {
        let enc = tokenizer
            .encode(format!(" {TEXT}"), false)
            .map_err(|e| e.to_string())?;
        ids.extend_from_slice(enc.get_ids());
    }
    ids.truncate(PROMPT_TOKENS);
    if std::env::args().nth(2).as_deref() == Some("passes") {
        return passes(&mut llama, &ids);
    }
    println!(
        "SmolLM2-135M, {PROMPT_TOKENS}-token prompt, {DECODE_TOKENS} decoded tokens, median of \
         {RUNS}, {} threads",
        candle_core::utils::get_num_threads()
    );
    println!("| decoding weights | prefill tokens/s | decode tokens/s | leading tokens as f32 | max |Δlogit| |");
    println!("|---|---|---|---|---|");
    let mut reference: Option<(Vec<u32>, Vec<f32>)> = None;
    llama.quantize_decoding(None)?;
    let mut rows = llama.row_decoder()?;
    for (name, dtype) in [
        ("f32 (graph)", Some(None)),
        ("f32 (rows)", None),
        ("**q8_0 (rows, the default)**", None),
        ("q4_0 (rows)", None),
        ("q4_1 (rows, the file's own blocks)", None),
        ("q8_0 (graph)", Some(Some(GgmlDType::Q8_0))),
        ("q4_1 (graph)", Some(Some(GgmlDType::Q4_1))),
        ("q4_0 (graph)", Some(Some(GgmlDType::Q4_0))),
    ] {
        match dtype {
            Some(d) => llama.quantize_decoding(d)?,
            None if name.contains("q8_0 (rows") => rows.quantize(RowFormat::Q8_0)?,
            None if name.starts_with("q4_0") => {
                rows = llama.row_decoder()?;
                rows.quantize(RowFormat::Q4_0)?
            }
            None if name.starts_with("q4_1") => {
                rows = llama.row_decoder()?;
                rows.quantize(RowFormat::Q4_1)?
            }
            None => {}
        }
        let once = |ids: &[u32]| match dtype {
            Some(_) => run(&llama, ids),
            None => run_rows(&rows, ids),
        };
        once(&ids[..64]); // warm-up: pages, thread pool, scratch buffers
        let runs: Vec<_> = (0..RUNS).map(|_| once(&ids)).collect();
        let prefill = median(runs.iter().map(|r| r.0).collect());
        let decode = median(runs.iter().map(|r| r.1).collect());
        let (tokens, first) = (&runs[0].2, &runs[0].3);
        let (same, delta) = match &reference {
            None => (DECODE_TOKENS, 0.0f32),
            Some((t, f)) => (
                t.iter().zip(tokens).take_while(|(a, b)| a == b).count(),
                f.iter()
                    .zip(first)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f32::max),
            ),
        };
        println!(
            "| {name} | {:.1} | {:.1} | {same}/{DECODE_TOKENS} | {delta:.3} |",
            PROMPT_TOKENS as f64 / prefill,
            DECODE_TOKENS as f64 / decode,
        );
        if reference.is_none() {
            reference = Some((tokens.clone(), first.clone()));
        }
    }
    passes(&mut llama, &ids)?;
    Ok(())
}

/// A speculative pass's cost: k tokens after a 100-token prompt on the default q8_0 copies,
/// against k passes of one token, and whether each row's logits agree with the one-token
/// passes' (the greedy choices a drafted "I saw" keeps).
/// Pass times, and the logits of every row of the last pass.
type Passes = (Vec<f64>, Vec<Vec<f32>>);

/// `RUNS` passes of the embedded tokens `x` on the graph, each from the end of the cached
/// prompt `base`.
fn timed_passes(
    llama: &Llama,
    base: &Cache,
    x: &Tensor,
) -> Result<Passes, Box<dyn std::error::Error>> {
    let mut c = base.clone();
    let at = c.len();
    let mut times = Vec::new();
    let mut rows = Vec::new();
    for _ in 0..RUNS {
        c.truncate(at)?;
        let t = Instant::now();
        let hidden = llama.forward_hidden(x, at, Some(&mut c), Ops::Fused)?;
        rows = llama.logits(&hidden.squeeze(0)?)?.to_vec2::<f32>()?;
        times.push(t.elapsed().as_secs_f64());
    }
    Ok((times, rows))
}

fn passes(llama: &mut Llama, ids: &[u32]) -> Result<(), Box<dyn std::error::Error>> {
    llama.quantize_decoding(Some(GgmlDType::Q8_0))?;
    let dev = Device::Cpu;
    let (prompt, fed) = (&ids[..100], &ids[100..116]);
    let embed = |llama: &Llama, t: &[u32]| llama.embed_ids(&Tensor::new(t, &dev)?.unsqueeze(0)?);
    llama.quantize_decoding(None)?;
    let mut decoder = llama.row_decoder()?;
    decoder.quantize(RowFormat::Q8_0)?;
    llama.quantize_decoding(Some(GgmlDType::Q8_0))?;
    let mut row_base = RowCache::default();
    decoder.forward(&decoder.embed(prompt)?, &mut row_base)?;
    let mut base = Cache::default();
    llama.forward_hidden(&embed(llama, prompt)?, 0, Some(&mut base), Ops::Fused)?;
    // The one-token passes' logits of each of `fed`.
    let mut cache = base.clone();
    let mut single = Vec::new();
    for (i, &t) in fed.iter().enumerate() {
        single
            .push(last_logits(llama, &embed(llama, &[t])?, 100 + i, &mut cache).to_vec1::<f32>()?);
    }
    println!(
        "\n| pass of k tokens | graph q8_0 ms | ms per token | one-token passes | same greedy \
         rows | graph f32 ms | rows q8_0 ms | same greedy rows |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let one = {
        let mut c = base.clone();
        let t = Instant::now();
        for _ in 0..RUNS {
            c.truncate(100)?;
            last_logits(llama, &embed(llama, &fed[..1])?, 100, &mut c);
        }
        t.elapsed().as_secs_f64() / RUNS as f64
    };
    for k in [1usize, 2, 4, 8, 16] {
        let (times, rows) = timed_passes(llama, &base, &embed(llama, &fed[..k])?)?;
        let argmax = |l: &[f32]| {
            l.iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map(|(i, _)| i)
        };
        let same = rows
            .iter()
            .zip(&single)
            .filter(|(a, b)| argmax(a) == argmax(b))
            .count();
        let ms = median(times) * 1e3;
        // The same pass on the f32 weights (candle's gemm), one-token passes against it.
        llama.quantize_decoding(None)?;
        let (f32_times, _) = timed_passes(llama, &base, &embed(llama, &fed[..k])?)?;
        llama.quantize_decoding(Some(GgmlDType::Q8_0))?;
        // The row decoder's q8_0 copies (several rows per pass over the weights).
        let mut row_times = Vec::new();
        let mut row_same = 0;
        for _ in 0..RUNS {
            let mut c = row_base.clone();
            let t = Instant::now();
            let hidden = decoder.forward(&decoder.embed(&fed[..k])?, &mut c)?;
            let logits = decoder.logits(&hidden);
            row_times.push(t.elapsed().as_secs_f64());
            let vocab = logits.len() / k;
            row_same = logits
                .chunks(vocab)
                .zip(&single)
                .filter(|(a, b)| argmax(a) == argmax(b))
                .count();
        }
        println!(
            "| {k} | {ms:.1} | {:.1} | {:.2} | {same}/{k} | {:.1} | {:.1} | {row_same}/{k} |",
            ms / k as f64,
            ms / (one * 1e3),
            median(f32_times) * 1e3,
            median(row_times) * 1e3,
        );
    }
    Ok(())
}
