//! `thor-standin`: the built-in simulator in place of AI2-THOR's Unity player. ai2thor 5.x
//! launches it as `local_executable_path` and talks to it over two named pipes.
//!
//! Environment (set by the ai2thor client): `AI2THOR_SERVER_TYPE=FIFO`,
//! `AI2THOR_FIFO_SERVER_PIPE_PATH` (we write), `AI2THOR_FIFO_CLIENT_PIPE_PATH` (we read).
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
use python_bridge::standin::StandIn;
use python_bridge::wire::{read_message, write_message, Field};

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
    match var("AI2THOR_SERVER_TYPE")?.as_str() {
        "FIFO" => {}
        other => {
            return Err(BridgeError::Launch(format!(
                "AI2THOR_SERVER_TYPE={other}: thor-standin speaks the FIFO protocol of ai2thor 5.x \
                 (leave server_class at its default)"
            )))
        }
    }
    let server_pipe = var("AI2THOR_FIFO_SERVER_PIPE_PATH")?;
    let client_pipe = var("AI2THOR_FIFO_CLIENT_PIPE_PATH")?;

    let data = python_bridge::default_data_dir();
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
    let mut standin = StandIn::new(Arc::new(layouts), Arc::new(constants), trajectories);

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
