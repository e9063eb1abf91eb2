//! `thor-standin`: the built-in simulator in place of AI2-THOR's Unity player. The ai2thor
//! client launches it as `local_executable_path`: 5.x talks over two named pipes, 2.1.0 (what
//! ALFRED pins) over HTTP with Python as the server.
//!
//! Environment (set by the ai2thor client): 5.x `AI2THOR_SERVER_TYPE=FIFO`,
//! `AI2THOR_FIFO_SERVER_PIPE_PATH` (we write), `AI2THOR_FIFO_CLIENT_PIPE_PATH` (we read);
//! or `AI2THOR_SERVER_TYPE=WSGI` with `AI2THOR_HOST`/`AI2THOR_PORT`; 2.1.0 `AI2THOR_HOST`,
//! `AI2THOR_PORT`, `AI2THOR_CLIENT_TOKEN`.
//! Ours: `SCENE_LLM_DATA` (the folder with layouts.json.gz and constants.json, default the
//! bundled data/alfred) and `SCENE_LLM_RECORDINGS` (`:`-separated trajectory files whose
//! scenes a restore is recognised from, default the bundled valid_seen.jsonl.gz).

use std::fs::OpenOptions;
use std::io::{BufReader, BufWriter};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use envs::alfred::{read_records, Constants, Layouts};
use python_bridge::error::{BridgeError, Result};
use python_bridge::standin::{Protocol, StandIn};
use python_bridge::wire::{http, read_message, write_message, Field};

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("thor-standin: {e}");
            ExitCode::FAILURE
        }
    }
}

fn var(name: &str) -> Result<String> {
    std::env::var(name).map_err(|_| {
        BridgeError::Launch(format!(
            "{name} is not set: thor-standin is started by the ai2thor client \
             (Controller(local_executable_path=...))"
        ))
    })
}

fn run() -> Result<()> {
    if std::env::args().any(|a| a == "--help" || a == "-h") {
        println!("{}", include_str!("thor_standin_help.txt"));
        return Ok(());
    }
    // 5.x names its transport; 2.1.0 only says where its HTTP server listens.
    let protocol =
        match std::env::var("AI2THOR_SERVER_TYPE").ok().as_deref() {
            Some("FIFO") => Protocol::Fifo5,
            Some("WSGI") => Protocol::Wsgi5,
            None if std::env::var_os("AI2THOR_PORT").is_some() => Protocol::Http2,
            None => return Err(BridgeError::Launch(
                "neither AI2THOR_SERVER_TYPE nor AI2THOR_PORT is set: thor-standin is started by \
                 the ai2thor client (Controller(local_executable_path=...))"
                    .into(),
            )),
            Some(other) => {
                return Err(BridgeError::Launch(format!(
                    "AI2THOR_SERVER_TYPE={other}: thor-standin speaks ai2thor 5.x's FIFO and \
                     WSGI protocols and 2.1.0's HTTP one"
                )))
            }
        };

    let data = envs::alfred::default_data_dir();
    let layouts = Layouts::load(&data.join("layouts.json.gz"))?;
    let constants = Constants::load(&data.join("constants.json"))?;
    let recordings: Vec<PathBuf> = match std::env::var_os("SCENE_LLM_RECORDINGS") {
        Some(v) => std::env::split_paths(&v).collect(),
        None => vec![data.join("valid_seen.jsonl.gz")],
    };
    let mut trajectories = Vec::new();
    for path in recordings.iter().filter(|p| !p.as_os_str().is_empty()) {
        for record in read_records(path)? {
            trajectories.push(Arc::new(record.parse()?));
        }
    }
    let mut standin =
        StandIn::new(Arc::new(layouts), Arc::new(constants), trajectories).with_protocol(protocol);
    match protocol {
        Protocol::Fifo5 => serve_fifo(&mut standin),
        Protocol::Http2 | Protocol::Wsgi5 => serve_http(&mut standin),
    }
}

/// ai2thor 2.1.0 (and 5.x's WSGI server): POST each result, read the next action from the
/// response.
fn serve_http(standin: &mut StandIn) -> Result<()> {
    let host = std::env::var("AI2THOR_HOST").unwrap_or_else(|_| "127.0.0.1".into());
    let port: u16 = var("AI2THOR_PORT")?
        .parse()
        .map_err(|_| BridgeError::Launch("AI2THOR_PORT is not a port number".into()))?;
    // Checked by the server when Python launched us; the field must exist either way.
    let token = std::env::var("AI2THOR_CLIENT_TOKEN").unwrap_or_default();
    let boundary = format!(
        "scene-llm-{:016x}",
        u64::from(std::process::id()).wrapping_mul(0x9e37_79b9_7f4a_7c15)
    );
    let mut client = http::Client::connect(&host, port)?;
    let mut reply = standin.hello()?;
    loop {
        let metadata = &reply[0].1;
        let body = http::multipart(&boundary, metadata, &token, &reply[1..]);
        let action = client.post(&boundary, &body)?;
        reply = match serde_json::from_slice::<serde_json::Value>(&action) {
            // stop() answers with a document without an action.
            Ok(v) if v.get("action").is_none() => return Ok(()),
            Ok(v) => standin.handle(&v)?,
            // Unreadable: answered as THOR answers a malformed action.
            Err(_) => standin.handle_json(&action)?,
        };
    }
}

/// ai2thor 5.x: two named pipes.
fn serve_fifo(standin: &mut StandIn) -> Result<()> {
    let server_pipe = var("AI2THOR_FIFO_SERVER_PIPE_PATH")?;
    let client_pipe = var("AI2THOR_FIFO_CLIENT_PIPE_PATH")?;

    // Opening order matters (FIFO opens block): server pipe for writing, the first message,
    // then the client pipe for reading.
    let io = |what: String| move |source| BridgeError::Io { what, source };
    let out = OpenOptions::new()
        .write(true)
        .open(&server_pipe)
        .map_err(io(format!("opening {server_pipe}")))?;
    let mut out = BufWriter::with_capacity(1 << 20, out);
    let hello = standin.hello()?;
    send(&mut out, &hello)?;
    let input = OpenOptions::new()
        .read(true)
        .open(&client_pipe)
        .map_err(io(format!("opening {client_pipe}")))?;
    let mut input = BufReader::new(input);
    while let Some(fields) = read_message(&mut input)? {
        let Some((_, body)) = fields.iter().find(|(t, _)| *t == Field::Action as u8) else {
            return Err(BridgeError::Wire(format!(
                "a message without an ACTION field (field types {:?})",
                fields.iter().map(|(t, _)| *t).collect::<Vec<_>>()
            )));
        };
        let reply = standin.handle_json(body)?;
        send(&mut out, &reply)?;
    }
    Ok(())
}

fn send(out: &mut impl std::io::Write, fields: &[(Field, Vec<u8>)]) -> Result<()> {
    let refs: Vec<(Field, &[u8])> = fields.iter().map(|(f, b)| (*f, b.as_slice())).collect();
    write_message(out, &refs)
}
