//! `scene-llm serve`: a live planning demo in the browser. The page lists the bundled tasks,
//! shows a scene's first frame and its annotated goals, takes an instruction, and streams each
//! high-level step as it happens (server-sent events): the RGB, depth and instance frames, the
//! controller's map with the path and the scene memory, the "I saw", the Next-step, its
//! low-level actions and the goal conditions met. Run, Step, Pause and Stop act at the gate
//! between steps. A finished episode's log opens in `scene-llm view`'s viewer.
//!
//! - [`session`]: the running episodes, their gates and the server's limit.
//! - [`run`]: one episode on a thread of its own.
//! - [`events`]: what the page hears.
//! - [`tasks`]: the tasks offered, searched by name and goal words.
//!
//! Nothing a client sends names a path: tasks are names in the list, episodes and their folders
//! are the server's own ids.

mod events;
mod run;
pub mod session;
mod tasks;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::sync::mpsc;

use crate::data::StaticData;
use crate::http::{
    drain, query_param, read_request, respond, respond_with, start_event_stream, BadRequest,
};
use crate::planning::SceneLlm;
use crate::viewer::{resolve, serve_file, Resolved};
pub use session::{Command, Control, Registry};
pub use tasks::Catalogue;

/// The longest instruction a client may type, in characters (ALFRED's longest goal is under
/// 300).
pub const MAX_INSTRUCTION_CHARS: usize = 500;
/// The largest request body read.
pub const MAX_BODY: usize = 8 * 1024;
/// A request must arrive whole within this.
const READ_TIMEOUT: Duration = Duration::from_secs(10);
/// An episode whose client does not open its event stream within this is stopped.
const ATTACH_TIMEOUT: Duration = Duration::from_secs(20);
/// A comment line this often keeps an idle stream open (and finds a client gone).
const PING: Duration = Duration::from_secs(2);
/// Events an episode may be ahead of its client (each a few hundred kB of pictures).
const EVENT_BUFFER: usize = 4;
/// The most tasks one search returns.
const MAX_LISTED: usize = 200;
/// A write to a client that takes longer than this means the client has stopped reading.
const WRITE_TIMEOUT: Duration = Duration::from_secs(30);
/// Pictures rendered at once for requests (start frames, viewers); more wait their turn.
const RENDERS_AT_ONCE: usize = 2;

const PAGE_HTML: &str = include_str!("page/index.html");
const PAGE_JS: &str = include_str!("page/live.js");
const PAGE_CSS: &str = include_str!("page/live.css");

/// A planner the page may choose: Scene-LLM from a checkpoint, or the ground-truth plan.
pub struct NamedPlanner {
    pub name: String,
    pub model: Option<Arc<SceneLlm>>,
}

/// What every request and episode of the server reads.
pub struct Shared {
    pub statics: StaticData,
    /// The episodes file the tasks come from (canonical: episode logs name it).
    pub data: PathBuf,
    pub catalogue: Catalogue,
    pub planners: Vec<NamedPlanner>,
    pub registry: Registry,
    /// Where each episode's folder (log and viewer) goes (canonical).
    pub out: PathBuf,
    /// One viewer written at a time.
    view_lock: Mutex<()>,
    renders: tokio::sync::Semaphore,
    /// Bound to a loopback address: requests must name a loopback host (no other site's page,
    /// through a name that resolves here, drives it).
    loopback: bool,
}

impl Shared {
    pub fn new(
        statics: StaticData,
        data: &Path,
        planners: Vec<NamedPlanner>,
        out: &Path,
        max_episodes: usize,
    ) -> Result<Shared> {
        anyhow::ensure!(max_episodes > 0, "--max-episodes must be at least 1");
        anyhow::ensure!(!planners.is_empty(), "no planner to offer");
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        Ok(Shared {
            statics,
            data: std::fs::canonicalize(data)
                .with_context(|| format!("reading {}", data.display()))?,
            catalogue: Catalogue::load(data)?,
            planners,
            registry: Registry::new(max_episodes),
            out: std::fs::canonicalize(out)
                .with_context(|| format!("reading {}", out.display()))?,
            view_lock: Mutex::new(()),
            renders: tokio::sync::Semaphore::new(RENDERS_AT_ONCE),
            loopback: true,
        })
    }
}

/// Serve on `addr` until the process ends; `ready` gets the bound address (port 0 picks one).
pub fn serve(mut shared: Shared, addr: &str, ready: impl FnOnce(SocketAddr)) -> Result<()> {
    crate::http::serve_forever(addr, "serve", |at| {
        shared.loopback = at.ip().is_loopback();
        let shared = Arc::new(shared);
        ready(at);
        move |stream| {
            let shared = shared.clone();
            // A client that hangs up mid-request is its own business.
            async move {
                let _ = answer(stream, shared).await;
            }
        }
    })
}

#[derive(Serialize)]
struct ErrorBody<'a> {
    error: &'a str,
}

async fn error(stream: &mut TcpStream, status: u16, message: &str) -> std::io::Result<()> {
    let body = serde_json::to_vec(&ErrorBody { error: message }).unwrap_or_default();
    respond(stream, status, "application/json", &body, true).await
}

async fn json(stream: &mut TcpStream, value: &impl Serialize) -> std::io::Result<()> {
    match serde_json::to_vec(value) {
        Ok(body) => respond(stream, 200, "application/json", &body, true).await,
        Err(e) => error(stream, 500, &e.to_string()).await,
    }
}

async fn answer(mut stream: TcpStream, shared: Arc<Shared>) -> std::io::Result<()> {
    let request = match tokio::time::timeout(READ_TIMEOUT, read_request(&mut stream, MAX_BODY))
        .await
    {
        Err(_) => {
            let m = format!(
                "the request did not arrive within {} s",
                READ_TIMEOUT.as_secs()
            );
            return error(&mut stream, 408, &m).await;
        }
        Ok(Err(BadRequest::Io(e))) => return Err(e),
        Ok(Err(bad)) => {
            let (status, m) = match bad {
                BadRequest::TooLarge { announced, limit } => (
                    413,
                    format!(
                        "the request body is {} bytes; this server reads at most {limit}",
                        announced.map_or_else(|| "too many".to_string(), |n| n.to_string())
                    ),
                ),
                BadRequest::NoLength => (411, "send the body with a Content-Length".to_string()),
                BadRequest::Malformed(m) => (400, m),
                BadRequest::Io(e) => return Err(e),
            };
            error(&mut stream, status, &m).await?;
            // The body was not read: let the client read the answer before the close.
            drain(&mut stream).await;
            return Ok(());
        }
        Ok(Ok(r)) => r,
    };
    if let Some(m) = refuse_origin(&shared, &request) {
        return error(&mut stream, 403, &m).await;
    }
    if request.method == "POST"
        && !request
            .content_type
            .as_deref()
            .is_some_and(|t| t.starts_with("application/json"))
    {
        return error(&mut stream, 415, "send the body as application/json").await;
    }
    let (method, path) = (request.method.as_str(), request.path.as_str());
    let get = method == "GET";
    match path {
        "/" | "/index.html" if get => {
            respond(
                &mut stream,
                200,
                "text/html; charset=utf-8",
                PAGE_HTML.as_bytes(),
                true,
            )
            .await
        }
        "/live.js" if get => {
            let kind = "text/javascript; charset=utf-8";
            respond(&mut stream, 200, kind, PAGE_JS.as_bytes(), true).await
        }
        "/live.css" if get => {
            respond(
                &mut stream,
                200,
                "text/css; charset=utf-8",
                PAGE_CSS.as_bytes(),
                true,
            )
            .await
        }
        "/api/config" if get => json(&mut stream, &config(&shared)).await,
        "/api/status" if get => json(&mut stream, &status(&shared)).await,
        "/api/tasks" if get => {
            let q = query_param(&request.query, "q").unwrap_or_default();
            let (matched, tasks) = shared.catalogue.search(&q, MAX_LISTED);
            json(&mut stream, &TaskList { matched, tasks }).await
        }
        "/api/start.png" if get => start_frame(&mut stream, &shared, &request.query).await,
        "/api/episodes" if method == "POST" => match create(&shared, &request.body) {
            Ok(created) => json(&mut stream, &created).await,
            Err((status, m)) => error(&mut stream, status, &m).await,
        },
        p if p.starts_with("/api/episodes/") => {
            let rest = &p["/api/episodes/".len()..];
            match (method, rest.split_once('/')) {
                ("GET", Some((id, "events"))) => stream_events(stream, &shared, id).await,
                ("POST", Some((id, "control"))) => {
                    control(&mut stream, &shared, id, &request.body).await
                }
                (_, Some((_, "events" | "control"))) => {
                    let m = "events are read with GET, control is sent with POST";
                    error(&mut stream, 405, m).await
                }
                _ => error(&mut stream, 404, &format!("no such resource: {p}")).await,
            }
        }
        p if p.starts_with("/view/") && get => view(&mut stream, &shared, p).await,
        "/" | "/index.html" | "/live.js" | "/live.css" | "/api/config" | "/api/status"
        | "/api/tasks" | "/api/start.png" | "/api/episodes" => {
            respond_with(
                &mut stream,
                405,
                "application/json",
                "Allow: GET, POST\r\n",
                br#"{"error":"this method does not apply here"}"#,
                true,
            )
            .await
        }
        p => error(&mut stream, 404, &format!("no such resource: {p}")).await,
    }
}

/// A loopback server refuses a request that names another host: a page elsewhere that reached
/// it through a name resolving here (a browser always sends the host it asked for).
fn refuse_origin(shared: &Shared, request: &crate::http::Request) -> Option<String> {
    if !shared.loopback {
        return None;
    }
    let host = request.host.as_deref()?;
    let name = match host.rsplit_once(':') {
        Some((name, port)) if port.bytes().all(|b| b.is_ascii_digit()) => name,
        _ => host,
    };
    let local =
        name.eq_ignore_ascii_case("localhost") || name == "[::1]" || name.starts_with("127.");
    let shown: String = host.chars().take(80).collect();
    (!local).then(|| format!("this server answers requests for localhost only, not for {shown:?}"))
}

#[derive(Serialize)]
struct Config {
    planners: Vec<String>,
    max_instruction_chars: usize,
    max_episodes: usize,
    tasks: usize,
}

fn config(shared: &Shared) -> Config {
    Config {
        planners: shared.planners.iter().map(|p| p.name.clone()).collect(),
        max_instruction_chars: MAX_INSTRUCTION_CHARS,
        max_episodes: shared.registry.capacity,
        tasks: shared.catalogue.len(),
    }
}

#[derive(Serialize)]
struct Status {
    running: usize,
    max_episodes: usize,
    finished: usize,
}

fn status(shared: &Shared) -> Status {
    Status {
        running: shared.registry.running_count(),
        max_episodes: shared.registry.capacity,
        finished: shared.registry.finished_count(),
    }
}

#[derive(Serialize)]
struct TaskList {
    matched: usize,
    tasks: Vec<tasks::TaskRow>,
}

/// `task=NAME&repeat=R`, checked against the catalogue.
fn episode_of(
    shared: &Shared,
    task: &str,
    repeat: usize,
) -> Result<envs::alfred::Episode, (u16, String)> {
    let Some(t) = shared.catalogue.get(task) else {
        return Err((404, shared.catalogue.unknown(task)));
    };
    let n = t.turk_annotations.anns.len();
    if repeat >= n.max(1) {
        return Err((
            400,
            format!(
                "repeat {repeat}, but {task} has {n} annotations (0 to {})",
                n.saturating_sub(1)
            ),
        ));
    }
    Ok(envs::alfred::Episode {
        trajectory: t.clone(),
        repeat_idx: repeat,
    })
}

/// The scene's first frame as the agent sees it at the start, as a PNG.
async fn start_frame(
    stream: &mut TcpStream,
    shared: &Arc<Shared>,
    query: &str,
) -> std::io::Result<()> {
    let task = query_param(query, "task").unwrap_or_default();
    let repeat = match query_param(query, "repeat").map(|r| r.parse::<usize>()) {
        None => 0,
        Some(Ok(r)) => r,
        Some(Err(_)) => return error(stream, 400, "repeat is not a number").await,
    };
    let episode = match episode_of(shared, &task, repeat) {
        Ok(e) => e,
        Err((status, m)) => return error(stream, status, &m).await,
    };
    let Ok(_turn) = shared.renders.acquire().await else {
        return error(stream, 503, "the server is shutting down").await;
    };
    let s = shared.clone();
    let png = tokio::task::spawn_blocking(move || -> Result<Vec<u8>> {
        use envs::Env;
        let mut sim = envs::Simulator::new(s.statics.layouts.clone(), s.statics.constants.clone());
        sim.reset(&episode)?;
        let f = sim.observe()?.frame;
        crate::pictures::png_bytes(f.width, f.height, &f.rgb)
    })
    .await;
    match png {
        Ok(Ok(png)) => respond(stream, 200, "image/png", &png, true).await,
        Ok(Err(e)) => error(stream, 500, &format!("{e:#}")).await,
        Err(e) => error(stream, 500, &e.to_string()).await,
    }
}

/// What a client sends to start an episode.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct NewEpisode {
    task: String,
    #[serde(default)]
    repeat: usize,
    /// The user's own instruction; none: the annotation's.
    #[serde(default)]
    goal: Option<String>,
    planner: String,
    /// Start running at once (else it waits for Run or Step).
    #[serde(default)]
    run: bool,
}

#[derive(Serialize)]
struct Created {
    id: String,
    events: String,
}

fn create(shared: &Arc<Shared>, body: &[u8]) -> Result<Created, (u16, String)> {
    let req: NewEpisode = serde_json::from_slice(body).map_err(|e| {
        (
            400,
            format!("the request body is not an episode request: {e}"),
        )
    })?;
    let episode = episode_of(shared, &req.task, req.repeat)?;
    let goal = match req.goal.as_deref().map(str::trim) {
        None => None,
        Some("") => return Err((400, "the instruction is empty".to_string())),
        Some(g) if g.chars().count() > MAX_INSTRUCTION_CHARS => {
            return Err((
                400,
                format!(
                    "the instruction is {} characters long; at most {MAX_INSTRUCTION_CHARS}",
                    g.chars().count()
                ),
            ))
        }
        Some(g) => Some(g.to_string()),
    };
    let Some(planner) = shared.planners.iter().position(|p| p.name == req.planner) else {
        let names: Vec<&str> = shared.planners.iter().map(|p| p.name.as_str()).collect();
        let shown: String = req.planner.chars().take(60).collect();
        return Err((
            400,
            format!(
                "no planner named {shown:?}; this server has {}",
                names.join(", ")
            ),
        ));
    };
    let (tx, rx) = mpsc::channel(EVENT_BUFFER);
    let control = Arc::new(Control::new(req.run));
    let (id, session) = shared
        .registry
        .open(|| session::Session {
            control: control.clone(),
            events: Mutex::new(Some(rx)),
        })
        .map_err(|session::Full(n)| {
            (
                503,
                format!("this server runs at most {n} episodes at once, and {n} are running; try again when one ends"),
            )
        })?;
    let job = run::Job {
        id: id.clone(),
        episode,
        planner,
        goal,
    };
    let s = shared.clone();
    if let Err(e) = std::thread::Builder::new()
        .name(format!("episode {id}"))
        .spawn(move || run::run(s, control, job, tx))
    {
        shared.registry.close(&id);
        return Err((503, format!("cannot start the episode's thread: {e}")));
    }
    // A client that never opens the stream does not hold its place.
    let (s, key) = (shared.clone(), id.clone());
    tokio::spawn(async move {
        tokio::time::sleep(ATTACH_TIMEOUT).await;
        let unread = session.events.lock().map(|mut e| e.take()).ok().flatten();
        if unread.is_some() {
            session.control.stop();
        }
        s.registry.attached(&key);
    });
    Ok(Created {
        events: format!("/api/episodes/{id}/events"),
        id,
    })
}

async fn stream_events(mut stream: TcpStream, shared: &Shared, id: &str) -> std::io::Result<()> {
    let Some(session) = shared.registry.get(id) else {
        let m = format!("no running episode {id} (it has ended, or never was)");
        return error(&mut stream, 404, &m).await;
    };
    let rx = session.events.lock().map(|mut e| e.take()).ok().flatten();
    shared.registry.attached(id);
    let Some(mut rx) = rx else {
        let m = format!("episode {id} is streamed to its client already (or was given up)");
        return error(&mut stream, 409, &m).await;
    };
    let control = session.control.clone();
    let sent = send_events(stream, &mut rx, &control).await;
    // However the stream ended, an episode not over yet has lost its client: it stops, and
    // dropping the receiver fails its next send.
    control.stop();
    drop(rx);
    sent
}

/// The events of one episode to its client until the last, or until the client goes.
async fn send_events(
    mut stream: TcpStream,
    rx: &mut mpsc::Receiver<events::Event>,
    control: &Arc<Control>,
) -> std::io::Result<()> {
    start_event_stream(&mut stream).await?;
    let (mut reader, mut writer) = stream.into_split();
    // The client sends nothing more: its end closing means it has gone, and its episode stops.
    let watch = control.clone();
    let watcher = tokio::spawn(async move {
        let mut buf = [0u8; 256];
        while let Ok(n) = reader.read(&mut buf).await {
            if n == 0 {
                break;
            }
        }
        watch.stop();
    });
    let sent: std::io::Result<()> = async {
        loop {
            let text = match tokio::time::timeout(PING, rx.recv()).await {
                Ok(Some(event)) => {
                    let last = event.is_last();
                    let text = event.to_sse().unwrap_or_else(|e| {
                        let data = serde_json::json!({ "kind": "error", "message": e.to_string() });
                        format!("event: error\ndata: {data}\n\n")
                    });
                    (text, last)
                }
                Ok(None) => return Ok(()),
                // Nothing new: the client gone (the watcher stopped the episode) ends the
                // stream; else a comment keeps it open.
                Err(_) if control.is_stopped() && rx.is_empty() => return Ok(()),
                Err(_) => (": ping\n\n".to_string(), false),
            };
            match tokio::time::timeout(WRITE_TIMEOUT, writer.write_all(text.0.as_bytes())).await {
                Ok(Ok(())) => {}
                Ok(Err(e)) => return Err(e),
                Err(_) => {
                    return Err(std::io::Error::new(
                        std::io::ErrorKind::TimedOut,
                        "the client stopped reading",
                    ))
                }
            }
            if text.1 {
                return Ok(());
            }
        }
    }
    .await;
    watcher.abort();
    let _ = writer.shutdown().await;
    sent
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ControlRequest {
    command: Command,
}

async fn control(
    stream: &mut TcpStream,
    shared: &Shared,
    id: &str,
    body: &[u8],
) -> std::io::Result<()> {
    let req: ControlRequest = match serde_json::from_slice(body) {
        Ok(r) => r,
        Err(e) => {
            let m = format!("the request body is not a command (run, step, pause or stop): {e}");
            return error(stream, 400, &m).await;
        }
    };
    let Some(session) = shared.registry.get(id) else {
        let m = format!("no running episode {id} (it has ended, or never was)");
        return error(stream, 404, &m).await;
    };
    session.control.command(req.command);
    json(stream, &serde_json::json!({ "ok": true })).await
}

/// Marks an episode's folder whose viewer is written whole.
const VIEW_WRITTEN: &str = ".viewer-written";

/// `/view/ID/…`: a finished episode in `scene-llm view`'s viewer, written the first time it
/// is asked for.
async fn view(stream: &mut TcpStream, shared: &Arc<Shared>, path: &str) -> std::io::Result<()> {
    let rest = &path["/view/".len()..];
    let Some((id, file)) = rest.split_once('/') else {
        let location = format!("Location: /view/{rest}/\r\n");
        return respond_with(stream, 302, "text/plain", &location, b"", true).await;
    };
    let Some(dir) = shared.registry.finished_dir(id) else {
        let m = format!("no finished episode {id} on this server");
        return error(stream, 404, &m).await;
    };
    if file == "log.jsonl" {
        // The log names paths on this machine; the viewer does not need it.
        return error(stream, 404, &format!("no {file} in the viewer of {id}")).await;
    }
    if !dir.join(VIEW_WRITTEN).is_file() {
        let Ok(_turn) = shared.renders.acquire().await else {
            return error(stream, 503, "the server is shutting down").await;
        };
        let s = shared.clone();
        let d = dir.clone();
        let title = format!("live episode {id}");
        let written = tokio::task::spawn_blocking(move || -> Result<()> {
            let _one = s.view_lock.lock().unwrap_or_else(|p| p.into_inner());
            if !d.join(VIEW_WRITTEN).is_file() {
                crate::viewer::write_single(
                    &d,
                    s.statics.layouts.clone(),
                    s.statics.constants.clone(),
                    &title,
                )?;
                // Written last: a viewer half written (a failure, a request in between) is
                // written again.
                crate::files::write_atomic(&d.join(VIEW_WRITTEN), b"")?;
            }
            Ok(())
        })
        .await;
        match written {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return error(stream, 500, &format!("{e:#}")).await,
            Err(e) => return error(stream, 500, &e.to_string()).await,
        }
    }
    match resolve(&dir, &format!("/{file}")) {
        Resolved::File(p) => serve_file(stream, &p, true).await,
        Resolved::Outside => error(stream, 403, "outside the episode's viewer").await,
        Resolved::Missing => error(stream, 404, &format!("no {file} in the viewer of {id}")).await,
    }
}
