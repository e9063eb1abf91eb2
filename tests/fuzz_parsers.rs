//! Every parser of outside input, fed mutations of real files (`fuzzing`): none may panic
//! or abort; each must answer an error instead. 2,000 inputs per parser here (a fixed seed);
//! `scripts/fuzz_soak.sh` runs 1,000,000 each from a random one.

use std::cell::RefCell;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use fuzzing::run;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn seed(path: &str) -> Vec<u8> {
    std::fs::read(repo().join(path)).unwrap()
}

/// A file the parser can open, rewritten for each input.
struct Scratch(tempfile::TempDir);

impl Scratch {
    fn new() -> Scratch {
        Scratch(tempfile::tempdir().unwrap())
    }
    fn write(&self, name: &str, bytes: &[u8]) -> PathBuf {
        let p = self.0.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    }
}

#[test]
fn trajectory_records() {
    let constants =
        envs::alfred::Constants::load(&repo().join("data/alfred/constants.json")).unwrap();
    let records =
        envs::alfred::read_records(&repo().join("data/alfred/valid_seen.jsonl.gz")).unwrap();
    let seeds: Vec<Vec<u8>> = records
        .iter()
        .step_by(60)
        .map(|r| r.text.clone().into_bytes())
        .collect();
    run("trajectory record", &seeds, |bytes| {
        let record = envs::alfred::Record {
            path: "fuzz.jsonl".into(),
            item: "line 1".into(),
            task_from_path: None,
            text: String::from_utf8_lossy(bytes).into_owned(),
        };
        if let Ok(t) = record.parse() {
            let _ = envs::alfred::Goal::from_trajectory(&t);
            let _ = envs::alfred::ground_truth_plan(&t, &constants);
        }
    });
}

#[test]
fn results_files_and_episode_logs() {
    let scratch = Scratch::new();
    run(
        "results file",
        &[seed("tests/fuzz_seeds/results.jsonl")],
        |bytes| {
            let p = scratch.write("r.jsonl", bytes);
            let _ = agent::eval::read_results(&p);
        },
    );
    run(
        "episode log",
        &[seed("tests/fuzz_seeds/episode_log.jsonl")],
        |bytes| {
            let p = scratch.write("log.jsonl", bytes);
            let _ = agent::episode_log::read_log(&p);
        },
    );
}

#[test]
fn checkpoint_state() {
    run("state.json", &[seed("data/model/state.json")], |bytes| {
        if let Ok(state) = serde_json::from_slice::<planner::train::TrainState>(bytes) {
            if state.validate().is_ok() {
                // What the loader does next with a valid state: the RoPE table and the sizes.
                let _ = state.card.model.head_dim();
            }
        }
    });
}

/// A small GGUF with the metadata and embedding the loader reads.
fn tiny_gguf() -> Vec<u8> {
    gguf_with_heads(2)
}

fn gguf_with_heads(heads: u32) -> Vec<u8> {
    use candle_core::quantized::{gguf_file, QTensor};
    let embd =
        candle_core::Tensor::zeros((8, 4), candle_core::DType::F32, &candle_core::Device::Cpu)
            .unwrap();
    let q = QTensor::quantize(&embd, candle_core::quantized::GgmlDType::F32).unwrap();
    let meta = [
        (
            "general.architecture",
            gguf_file::Value::String("llama".into()),
        ),
        ("llama.embedding_length", gguf_file::Value::U32(4)),
        ("llama.feed_forward_length", gguf_file::Value::U32(8)),
        ("llama.block_count", gguf_file::Value::U32(1)),
        ("llama.attention.head_count", gguf_file::Value::U32(heads)),
        ("llama.attention.head_count_kv", gguf_file::Value::U32(1)),
        ("llama.context_length", gguf_file::Value::U32(16)),
        (
            "llama.attention.layer_norm_rms_epsilon",
            gguf_file::Value::F32(1e-5),
        ),
    ];
    let meta: Vec<(&str, &gguf_file::Value)> = meta.iter().map(|(k, v)| (*k, v)).collect();
    let mut out = std::io::Cursor::new(Vec::new());
    gguf_file::write(&mut out, &meta, &[("token_embd.weight", &q)]).unwrap();
    out.into_inner()
}

/// Zero heads once divided by zero in the decoder: the GGUF config is refused by field.
#[test]
fn a_gguf_with_zero_heads_is_refused() {
    let scratch = Scratch::new();
    let p = scratch.write("m.gguf", &gguf_with_heads(0));
    let err = planner::model::gguf::GgufFile::open(&p)
        .unwrap()
        .config()
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("m.gguf") && err.contains("num_heads is 0"),
        "{err}"
    );
}

#[test]
fn gguf_and_safetensors_headers() {
    let scratch = Scratch::new();
    let gguf = tiny_gguf();
    // The seed itself is a model the loader accepts.
    let p = scratch.write("m.gguf", &gguf);
    planner::model::gguf::GgufFile::open(&p)
        .unwrap()
        .config()
        .unwrap();
    run("GGUF header", &[gguf], |bytes| {
        let p = scratch.write("m.gguf", bytes);
        if let Ok(f) = planner::model::gguf::GgufFile::open(&p) {
            let _ = f.config();
        }
    });
    let mut tensors = std::collections::HashMap::new();
    tensors.insert(
        "w".to_string(),
        candle_core::Tensor::ones((3, 2), candle_core::DType::F32, &candle_core::Device::Cpu)
            .unwrap(),
    );
    let p = scratch.0.path().join("w.safetensors");
    candle_core::safetensors::save(&tensors, &p).unwrap();
    run(
        "safetensors header",
        &[std::fs::read(&p).unwrap()],
        |bytes| {
            let _ = candle_core::safetensors::load_buffer(bytes, &candle_core::Device::Cpu);
        },
    );
}

#[test]
fn wire_frames_and_http_responses() {
    let mut frame = Vec::new();
    python_bridge::wire::write_message(
        &mut frame,
        &[
            (
                python_bridge::wire::Field::Action,
                br#"{"action": "MoveAhead"}"#,
            ),
            (python_bridge::wire::Field::Metadata, b"{}"),
        ],
    )
    .unwrap();
    run("wire frame", &[frame], |bytes| {
        let mut r = bytes;
        while let Ok(Some(_)) = python_bridge::wire::read_message(&mut r) {}
    });
    let response = b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: 24\r\n\
                     Connection: keep-alive\r\n\r\n{\"action\": \"MoveAhead\"}\n"
        .to_vec();
    run("HTTP response", &[response], |bytes| {
        let mut r = std::io::BufReader::new(bytes);
        let _ = python_bridge::wire::http::read_response(&mut r);
    });
}

#[test]
fn stand_in_actions() {
    let data = repo().join("data/alfred");
    let layouts = envs::alfred::Layouts::load(&data.join("layouts.json.gz")).unwrap();
    let constants = envs::alfred::Constants::load(&data.join("constants.json")).unwrap();
    let records = envs::alfred::read_records(&data.join("valid_seen.jsonl.gz")).unwrap();
    let first = Arc::new(records[0].parse().unwrap());
    let scene = format!("FloorPlan{}", first.scene.scene_num);
    let standin = RefCell::new(python_bridge::standin::StandIn::new(
        Arc::new(layouts),
        Arc::new(constants),
        [first],
    ));
    let actions: Vec<Vec<u8>> = [
        format!(r#"{{"action": "Reset", "sceneName": "{scene}", "sequenceId": 0}}"#),
        r#"{"action": "Initialize", "gridSize": 0.25, "renderDepthImage": true, "sequenceId": 1}"#
            .into(),
        r#"{"action": "MoveAhead", "sequenceId": 2}"#.into(),
        r#"{"action": "LookDown", "degrees": 15, "sequenceId": 3}"#.into(),
        r#"{"action": "TeleportFull", "x": 1.0, "y": 0.9, "z": -1.5, "rotation": {"y": 90}, "horizon": 30, "sequenceId": 4}"#.into(),
        r#"{"action": "PickupObject", "objectId": "Mug|+01.00|+00.90|-01.50", "sequenceId": 5}"#.into(),
    ]
    .into_iter()
    .map(String::into_bytes)
    .collect();
    run("stand-in action JSON", &actions, |bytes| {
        let mut s = standin.borrow_mut();
        if let Ok(reply) = s.handle_json(bytes) {
            let _ = std::io::sink().write_all(&reply.len().to_le_bytes());
        }
    });
}
