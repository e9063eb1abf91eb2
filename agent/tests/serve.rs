//! `scene-llm serve`, the live demo: the real server on loopback, driven by raw HTTP clients
//! (twenty at once, hostile ones) and by headless Chromium over the DevTools protocol. Each
//! result is checked against the same episode run by the library or the CLI demo.
#![allow(clippy::unwrap_used)] // the helpers below are test code too

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde_json::{json, Value};

mod common;
use common::chromium;

/// README's demo task.
const DEMO_TASK: &str = "pick_heat_then_place_in_recep-Apple-None-DiningTable-26";

/// A `scene-llm serve` on a free loopback port, killed when dropped.
struct Server {
    child: Child,
    addr: String,
}

impl Server {
    fn start(out: &Path, extra: &[&str]) -> Server {
        let mut child = Command::new(env!("CARGO_BIN_EXE_scene-llm"))
            .args(["serve", "127.0.0.1:0", "--out"])
            .arg(out)
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let addr = line
            .split("http://")
            .nth(1)
            .and_then(|r| r.split('/').next())
            .unwrap_or_else(|| panic!("no address in {line:?}"))
            .to_string();
        Server { child, addr }
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One request; the status and the body.
fn http(addr: &str, method: &str, path: &str, body: &[u8]) -> (u16, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(120))).unwrap();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n",
        body.len()
    )
    .unwrap();
    s.write_all(body).unwrap();
    let mut out = Vec::new();
    s.read_to_end(&mut out).unwrap();
    let end = out.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = String::from_utf8_lossy(&out[..end]).into_owned();
    let status = head.split(' ').nth(1).unwrap().parse().unwrap();
    (status, out[end + 4..].to_vec())
}

fn get_json(addr: &str, path: &str) -> Value {
    let (status, body) = http(addr, "GET", path, b"");
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    serde_json::from_slice(&body).unwrap()
}

fn post(addr: &str, path: &str, body: &Value) -> (u16, Value) {
    let (status, body) = http(addr, "POST", path, body.to_string().as_bytes());
    (status, serde_json::from_slice(&body).unwrap())
}

/// The bytes sent as they are; the whole reply.
fn raw(addr: &str, bytes: &[u8]) -> String {
    let mut s = TcpStream::connect(addr).unwrap();
    s.write_all(bytes).unwrap();
    let mut reply = String::new();
    s.read_to_string(&mut reply).unwrap();
    reply
}

/// The server's error message for a request that must fail with `status`.
fn refused(addr: &str, method: &str, path: &str, body: &[u8], status: u16) -> String {
    let (got, body) = http(addr, method, path, body);
    let text = String::from_utf8_lossy(&body).into_owned();
    assert_eq!(got, status, "{method} {path}: {text}");
    let v: Value = serde_json::from_str(&text).unwrap();
    v["error"].as_str().unwrap().to_string()
}

/// An open event stream of one episode.
struct Events {
    reader: BufReader<TcpStream>,
}

impl Events {
    fn open(addr: &str, id: &str) -> Events {
        let mut s = TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(300))).unwrap();
        write!(
            s,
            "GET /api/episodes/{id}/events HTTP/1.1\r\nHost: {addr}\r\n\r\n"
        )
        .unwrap();
        let mut reader = BufReader::new(s);
        let mut line = String::new();
        reader.read_line(&mut line).unwrap();
        assert!(line.starts_with("HTTP/1.1 200"), "{line}");
        while line != "\r\n" {
            line.clear();
            reader.read_line(&mut line).unwrap();
        }
        Events { reader }
    }

    /// The names of the events that arrive within `d` (pings skipped).
    fn names_within(&mut self, d: Duration) -> Vec<String> {
        let deadline = Instant::now() + d;
        let mut names = Vec::new();
        let mut line = String::new();
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            self.reader.get_ref().set_read_timeout(Some(left)).unwrap();
            line.clear();
            match self.reader.read_line(&mut line) {
                Ok(0) => break,
                Ok(_) => {
                    if let Some(n) = line.trim_end().strip_prefix("event: ") {
                        names.push(n.to_string());
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    break
                }
                Err(e) => panic!("{e}"),
            }
        }
        self.reader
            .get_ref()
            .set_read_timeout(Some(Duration::from_secs(300)))
            .unwrap();
        names
    }

    /// The next event (pings skipped): its name and data; `None` when the stream ends.
    fn next(&mut self) -> Option<(String, Value)> {
        let (mut name, mut line) = (String::new(), String::new());
        loop {
            line.clear();
            if self.reader.read_line(&mut line).unwrap() == 0 {
                return None;
            }
            let l = line.trim_end_matches('\n');
            if let Some(n) = l.strip_prefix("event: ") {
                name = n.to_string();
            } else if let Some(d) = l.strip_prefix("data: ") {
                return Some((name, serde_json::from_str(d).unwrap()));
            }
        }
    }
}

/// The full name of the bundled trajectory whose name contains `part`.
fn task_named(addr: &str, part: &str) -> Value {
    let list = get_json(addr, &format!("/api/tasks?q={part}"));
    assert_eq!(list["matched"], 1, "{part}: {list}");
    list["tasks"][0].clone()
}

/// Resident and peak memory of a process, in kB (Linux).
fn memory_kb(pid: u32) -> (u64, u64) {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let field = |name: &str| -> u64 {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next())
            .unwrap()
            .parse()
            .unwrap()
    };
    (field("VmRSS:"), field("VmHWM:"))
}

fn wait_until(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < timeout, "{what}: not within {timeout:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// What one client of the load test does: start its episode, read its events; a leaver steps
/// once and hangs up.
fn client(addr: &str, task: &str, planner: &str, leaves: bool) -> (String, Vec<(String, Value)>) {
    let (status, created) = post(
        addr,
        "/api/episodes",
        &json!({ "task": task, "repeat": 0, "planner": planner, "run": !leaves }),
    );
    assert_eq!(status, 200, "{created}");
    let id = created["id"].as_str().unwrap().to_string();
    let mut events = Events::open(addr, &id);
    if leaves {
        let (s, _) = post(
            addr,
            &format!("/api/episodes/{id}/control"),
            &json!({"command": "step"}),
        );
        assert_eq!(s, 200);
    }
    let mut seen = Vec::new();
    while let Some(e) = events.next() {
        let (done, step) = (e.0 == "end" || e.0 == "error", e.0 == "step");
        seen.push(e);
        if done || (leaves && step) {
            break;
        }
    }
    (id, seen)
}

#[test]
fn twenty_clients_at_once_each_get_their_own_episode_and_those_who_leave_free_theirs() {
    let (statics, model, _) = common::bundled_episode(DEMO_TASK);
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &[]);
    let addr = server.addr.clone();
    let config = get_json(&addr, "/api/config");
    assert_eq!(config["planners"], json!(["scene-llm", "oracle"]));
    let all = get_json(&addr, "/api/tasks?q=");
    let tasks: Vec<String> = all["tasks"].as_array().unwrap()[..20]
        .iter()
        .map(|t| t["task"].as_str().unwrap().to_string())
        .collect();
    // Every fifth client plans with the bundled model, the rest with the ground truth; every
    // fourth steps once and hangs up.
    let planner_of = |i: usize| {
        if i.is_multiple_of(5) {
            "scene-llm"
        } else {
            "oracle"
        }
    };
    let leaves = |i: usize| i % 4 == 3;
    let (rss_idle, _) = memory_kb(server.pid());
    let round = |label: &str| -> Vec<(String, Vec<(String, Value)>)> {
        let handles: Vec<_> = (0..20)
            .map(|i| {
                let (addr, task) = (addr.clone(), tasks[i].clone());
                std::thread::spawn(move || client(&addr, &task, planner_of(i), leaves(i)))
            })
            .collect();
        let got: Vec<_> = handles.into_iter().map(|h| h.join().unwrap()).collect();
        wait_until(
            &format!("{label}: every episode freed"),
            Duration::from_secs(60),
            || get_json(&addr, "/api/status")["running"] == 0,
        );
        got
    };
    let first = round("first round");
    let (rss_first, _) = memory_kb(server.pid());
    let records = envs::alfred::read_records(&agent::data::default_trajectories()).unwrap();
    let mut ids = std::collections::HashSet::new();
    for (i, (id, events)) in first.iter().enumerate() {
        assert!(ids.insert(id.clone()), "episode id {id} given twice");
        let (name, start) = &events[0];
        assert_eq!(name, "start");
        assert_eq!(start["id"], id.as_str());
        assert_eq!(
            start["task"],
            tasks[i].as_str(),
            "client {i} got another's episode"
        );
        assert_eq!(start["planner"], planner_of(i));
        let steps: Vec<&Value> = events
            .iter()
            .filter(|(n, _)| n == "step")
            .map(|(_, v)| v)
            .collect();
        for (k, s) in steps.iter().enumerate() {
            assert_eq!(s["n"], k + 1);
            for f in ["rgb", "depth", "seg", "map"] {
                let url = s["frames"][f].as_str().unwrap();
                assert!(url.starts_with("data:image/png;base64,iVBOR"), "{f}");
            }
        }
        let log = dir.path().join(id).join("log.jsonl");
        let lines: Vec<Value> = std::fs::read_to_string(&log)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        let logged = &lines.last().unwrap()["result"];
        if leaves(i) {
            // It hung up after its one step: its episode stopped there, one step done.
            let done = lines.iter().filter(|l| l["kind"] == "high_level").count();
            assert_eq!(done, 1, "client {i}");
            assert_eq!(logged["ended_because"], "stopped by the user", "client {i}");
            continue;
        }
        // The same episode run here by the library, with the same planner.
        let t = records
            .iter()
            .map(|r| r.parse().unwrap())
            .find(|t: &envs::alfred::Trajectory| t.task == tasks[i])
            .unwrap();
        let episode = envs::alfred::Episode {
            trajectory: Arc::new(t),
            repeat_idx: 0,
        };
        let planner = if planner_of(i) == "oracle" {
            agent::episode::Planner::Oracle
        } else {
            agent::episode::Planner::SceneLlm(&model)
        };
        let mut sim = envs::Simulator::new(statics.layouts.clone(), statics.constants.clone());
        let (want, records) = agent::episode::run_episode(
            &mut sim,
            &episode,
            &statics.constants,
            &planner,
            &agent::episode::LoopOptions::default(),
        )
        .unwrap();
        let (name, end) = events.last().unwrap();
        assert_eq!(name, "end", "client {i}: {end}");
        assert_eq!(end["success"], want.success, "client {i}");
        assert_eq!(end["goal_conditions_met"], want.goal_conditions_met);
        assert_eq!(end["path_len_agent"], want.path_len_agent);
        assert_eq!(end["ended_because"], want.ended_because.to_string());
        assert_eq!(steps.len(), records.len(), "client {i}");
        for (s, r) in steps.iter().zip(&records) {
            assert_eq!(s["step"], r.step.as_str());
            assert_eq!(s["actions"].as_array().unwrap().len(), r.actions.len());
        }
        assert_eq!(logged["success"], want.success);
    }
    assert_eq!(get_json(&addr, "/api/status")["finished"], 20);
    // Two more rounds add less than the first did (each episode's memory is freed: an
    // episode's scene memory and map left behind would add about as much again per round),
    // and the peak stays far below the machine's.
    round("second round");
    round("third round");
    let (rss_third, peak) = memory_kb(server.pid());
    eprintln!(
        "server memory: idle {rss_idle} kB, after a round {rss_first} kB, after three \
         {rss_third} kB, peak {peak} kB"
    );
    assert!(
        rss_third - rss_first < rss_first - rss_idle,
        "memory grew from {rss_first} kB to {rss_third} kB over two more rounds"
    );
    assert!(peak < 4 * 1024 * 1024, "peak {peak} kB");
    assert_eq!(get_json(&addr, "/api/status")["finished"], 60);
}

#[test]
fn hostile_requests_get_their_message_and_the_server_keeps_serving() {
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(dir.path(), &["--max-episodes", "2"]);
    let addr = server.addr.as_str();
    let task = task_named(addr, DEMO_TASK)["task"]
        .as_str()
        .unwrap()
        .to_string();
    let alive = || assert_eq!(get_json(addr, "/api/status")["max_episodes"], 2);
    let episode = |extra: Value| {
        let mut body = json!({ "task": task, "planner": "oracle" });
        for (k, v) in extra.as_object().unwrap() {
            body[k] = v.clone();
        }
        body.to_string().into_bytes()
    };
    let long = "a".repeat(501);
    let m = refused(
        addr,
        "POST",
        "/api/episodes",
        &episode(json!({ "goal": long })),
        400,
    );
    assert!(
        m.contains("501 characters") && m.contains("at most 500"),
        "{m}"
    );
    alive();
    let m = refused(
        addr,
        "POST",
        "/api/episodes",
        &episode(json!({ "goal": "  " })),
        400,
    );
    assert!(m.contains("empty"), "{m}");
    let m = refused(
        addr,
        "POST",
        "/api/episodes",
        &episode(json!({ "task": "pick_heat_then_place_in_recep-Apple-None-DiningTable-2" })),
        404,
    );
    assert!(
        m.contains("no task named") && m.contains("did you mean"),
        "{m}"
    );
    let m = refused(
        addr,
        "POST",
        "/api/episodes",
        &episode(json!({ "task": "../../etc/passwd" })),
        404,
    );
    assert!(m.contains("no task named"), "{m}");
    let m = refused(
        addr,
        "POST",
        "/api/episodes",
        &episode(json!({ "repeat": 9 })),
        400,
    );
    assert!(m.contains("repeat 9") && m.contains("3 annotations"), "{m}");
    let m = refused(
        addr,
        "POST",
        "/api/episodes",
        &episode(json!({ "planner": "gpt" })),
        400,
    );
    assert!(
        m.contains("no planner named \"gpt\"") && m.contains("scene-llm, oracle"),
        "{m}"
    );
    let m = refused(addr, "POST", "/api/episodes", b"{\"task\": ", 400);
    assert!(m.contains("not an episode request"), "{m}");
    let m = refused(
        addr,
        "POST",
        "/api/episodes",
        &episode(json!({ "path": "/etc" })),
        400,
    );
    assert!(m.contains("unknown field `path`"), "{m}");
    alive();
    // Not JSON, or a page of another site reaching this server by a name that resolves here.
    let reply = raw(
        addr,
        b"POST /api/episodes HTTP/1.1\r\nContent-Type: text/plain\r\nContent-Length: 2\r\n\r\n{}",
    );
    assert!(
        reply.starts_with("HTTP/1.1 415") && reply.contains("application/json"),
        "{reply}"
    );
    let reply = raw(
        addr,
        b"GET /api/status HTTP/1.1\r\nHost: evil.example:8080\r\n\r\n",
    );
    assert!(
        reply.starts_with("HTTP/1.1 403") && reply.contains("localhost only"),
        "{reply}"
    );
    let long_name = "x".repeat(5000);
    let m = refused(
        addr,
        "POST",
        "/api/episodes",
        &episode(json!({ "task": long_name })),
        404,
    );
    assert!(m.contains("longer than any task"), "{m}");
    // A body over the limit is refused from its length, before it is read; the client that
    // sends it whole still reads the answer.
    let mut big = b"POST /api/episodes HTTP/1.1\r\nContent-Type: application/json\r\nContent-Length: 100000\r\n\r\n".to_vec();
    big.extend(vec![b' '; 100_000]);
    let reply = raw(addr, &big);
    assert!(reply.starts_with("HTTP/1.1 413"), "{reply}");
    assert!(
        reply.contains("100000 bytes") && reply.contains("at most 8192"),
        "{reply}"
    );
    let reply = raw(addr, b"GARBAGE\r\n\r\n");
    assert!(
        reply.starts_with("HTTP/1.1 400") && reply.contains("request line"),
        "{reply}"
    );
    // A client that connects and says nothing, then hangs up, harms nobody.
    drop(TcpStream::connect(addr).unwrap());
    alive();
    // Paths: nothing outside the server's own pages and episodes.
    for path in [
        "/../../etc/passwd",
        "/view/../../etc/passwd",
        "/api/episodes/../../etc/passwd/events",
        "/etc/passwd",
    ] {
        let (status, _) = http(addr, "GET", path, b"");
        assert!(status == 404 || status == 403, "{path}: {status}");
    }
    let m = refused(addr, "GET", "/api/start.png?task=/etc/passwd", b"", 404);
    assert!(m.contains("no task named"), "{m}");
    let m = refused(addr, "GET", "/api/episodes/nope/events", b"", 404);
    assert!(m.contains("no running episode nope"), "{m}");
    let m = refused(
        addr,
        "POST",
        "/api/episodes/nope/control",
        br#"{"command":"run"}"#,
        404,
    );
    assert!(m.contains("no running episode nope"), "{m}");
    let m = refused(addr, "DELETE", "/api/episodes", b"", 405);
    assert!(m.contains("method"), "{m}");
    // More episodes than the server allows: the third waits for a place.
    let open = |_| {
        let (status, created) = post(
            addr,
            "/api/episodes",
            &json!({ "task": task, "planner": "oracle" }),
        );
        assert_eq!(status, 200, "{created}");
        created["id"].as_str().unwrap().to_string()
    };
    let ids: Vec<String> = (0..2).map(open).collect();
    let streams: Vec<Events> = ids.iter().map(|id| Events::open(addr, id)).collect();
    let m = refused(addr, "POST", "/api/episodes", &episode(json!({})), 503);
    assert!(m.contains("at most 2 episodes"), "{m}");
    let m = refused(
        addr,
        "GET",
        &format!("/api/episodes/{}/events", ids[0]),
        b"",
        409,
    );
    assert!(m.contains("streamed to its client already"), "{m}");
    let m = refused(
        addr,
        "POST",
        &format!("/api/episodes/{}/control", ids[0]),
        br#"{"command":"explode"}"#,
        400,
    );
    assert!(m.contains("not a command"), "{m}");
    // Stopping one frees its place.
    let (s, _) = post(
        addr,
        &format!("/api/episodes/{}/control", ids[0]),
        &json!({"command": "stop"}),
    );
    assert_eq!(s, 200);
    wait_until("the stopped episode freed", Duration::from_secs(30), || {
        get_json(addr, "/api/status")["running"] == 1
    });
    let third = open(0);
    let mut e = Events::open(addr, &third);
    // A client that disconnects mid-episode: its paused episode ends and frees its place.
    drop(streams);
    wait_until(
        "the abandoned episode freed",
        Duration::from_secs(30),
        || get_json(addr, "/api/status")["running"] == 1,
    );
    // Step takes exactly one high-level step, then nothing comes while it waits.
    assert_eq!(e.next().unwrap().0, "start");
    let (s, _) = post(
        addr,
        &format!("/api/episodes/{third}/control"),
        &json!({"command": "step"}),
    );
    assert_eq!(s, 200);
    assert_eq!(e.next().unwrap().0, "plan");
    assert_eq!(e.next().unwrap().0, "step");
    assert_eq!(e.names_within(Duration::from_secs(3)), Vec::<String>::new());
    let (s, _) = post(
        addr,
        &format!("/api/episodes/{third}/control"),
        &json!({"command": "run"}),
    );
    assert_eq!(s, 200);
    let mut last = None;
    while let Some(ev) = e.next() {
        last = Some(ev);
    }
    let (name, end) = last.unwrap();
    assert_eq!(name, "end", "{end}");
    // Its viewer: written when first asked for, inside the episode's own folder only.
    let view = end["view"].as_str().unwrap();
    let (status, html) = http(addr, "GET", view, b"");
    assert_eq!(status, 200);
    assert!(String::from_utf8_lossy(&html).contains("scene-llm viewer"));
    let episode_js = format!(
        "{view}episodes/{}.js",
        end["view_episode"].as_str().unwrap().replace('%', "%25")
    );
    assert_eq!(http(addr, "GET", &episode_js, b"").0, 200, "{episode_js}");
    let (status, _) = http(addr, "GET", &format!("{view}%2e%2e/%2e%2e/etc/passwd"), b"");
    assert_eq!(status, 403);
    alive();
}

/// Headless Chromium driven over the DevTools protocol.
struct Browser {
    child: Child,
    ws: tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>,
    session: String,
    next: u64,
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Browser {
    fn open(chromium: &Path, profile: &Path, url: &str) -> Browser {
        let mut child = Command::new(chromium)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-background-networking",
                "--disable-dev-shm-usage",
                "--hide-scrollbars",
                "--window-size=1400,1100",
                "--remote-debugging-port=0",
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .arg(url)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let stderr = BufReader::new(child.stderr.take().unwrap());
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in stderr.lines().map_while(Result::ok) {
                if let Some(at) = line.find("ws://") {
                    let _ = tx.send(line[at..].trim().to_string());
                }
            }
        });
        let endpoint = rx.recv_timeout(Duration::from_secs(60)).unwrap();
        let (ws, _) = tungstenite::connect(endpoint.as_str()).unwrap();
        let mut b = Browser {
            child,
            ws,
            session: String::new(),
            next: 0,
        };
        let targets = b.call("Target.getTargets", json!({}));
        let page = targets["targetInfos"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["type"] == "page")
            .unwrap()["targetId"]
            .clone();
        let attached = b.call(
            "Target.attachToTarget",
            json!({ "targetId": page, "flatten": true }),
        );
        b.session = attached["sessionId"].as_str().unwrap().to_string();
        b
    }

    fn call(&mut self, method: &str, params: Value) -> Value {
        self.next += 1;
        let mut message = json!({ "id": self.next, "method": method, "params": params });
        if !self.session.is_empty() {
            message["sessionId"] = json!(self.session);
        }
        self.ws
            .send(tungstenite::Message::Text(message.to_string().into()))
            .unwrap();
        loop {
            let m = self.ws.read().unwrap();
            let tungstenite::Message::Text(text) = m else {
                continue;
            };
            let v: Value = serde_json::from_str(text.as_str()).unwrap();
            if v["id"] == self.next {
                assert!(v.get("error").is_none(), "{method}: {v}");
                return v["result"].clone();
            }
        }
    }

    /// A JavaScript expression's value.
    fn eval(&mut self, expression: &str) -> Value {
        let r = self.call(
            "Runtime.evaluate",
            json!({ "expression": expression, "returnByValue": true, "awaitPromise": true }),
        );
        assert!(r.get("exceptionDetails").is_none(), "{expression}: {r}");
        r["result"]["value"].clone()
    }

    fn wait_for(&mut self, what: &str, expression: &str, timeout: Duration) {
        let start = Instant::now();
        while self.eval(expression) != json!(true) {
            assert!(start.elapsed() < timeout, "{what}: not within {timeout:?}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// A left click at the middle of the element, as a mouse makes it.
    fn click(&mut self, selector: &str) {
        let at = self.eval(&format!(
            "(() => {{ const e = document.querySelector({}); e.scrollIntoView({{block: 'center'}}); \
             const r = e.getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2]; }})()",
            json!(selector)
        ));
        for kind in ["mousePressed", "mouseReleased"] {
            self.call(
                "Input.dispatchMouseEvent",
                json!({ "type": kind, "x": at[0], "y": at[1], "button": "left", "clickCount": 1 }),
            );
        }
    }

    /// Types `text` into the element, replacing what it holds, as a keyboard would.
    fn type_into(&mut self, selector: &str, text: &str) {
        self.eval(&format!(
            "(() => {{ const e = document.querySelector({}); e.focus(); e.select(); }})()",
            json!(selector)
        ));
        self.call("Input.insertText", json!({ "text": text }));
    }

    /// The page as it shows now (`whole`: all of it, from the top), saved at `path` (a PNG);
    /// its bytes.
    fn screenshot(&mut self, path: &Path, whole: bool) -> Vec<u8> {
        if whole {
            self.eval("window.scrollTo(0, 0)");
        }
        let shot = self.call(
            "Page.captureScreenshot",
            json!({ "format": "png", "captureBeyondViewport": whole }),
        );
        let png = base64::decode(shot["data"].as_str().unwrap()).unwrap();
        std::fs::write(path, &png).unwrap();
        eprintln!("screenshot: {}", path.display());
        png
    }

    fn count(&mut self, selector: &str) -> u64 {
        self.eval(&format!(
            "document.querySelectorAll({}).length",
            json!(selector)
        ))
        .as_u64()
        .unwrap()
    }
}

/// The number of distinct colours in a rectangle of an RGBA/RGB screenshot.
fn colours_in(png_bytes: &[u8], rect: &Value) -> usize {
    let decoder = png::Decoder::new(png_bytes);
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let channels = info.color_type.samples();
    let (x0, y0) = (
        rect[0].as_f64().unwrap() as usize,
        rect[1].as_f64().unwrap() as usize,
    );
    let (w, h) = (
        rect[2].as_f64().unwrap() as usize,
        rect[3].as_f64().unwrap() as usize,
    );
    let mut colours = std::collections::HashSet::new();
    for y in y0..(y0 + h).min(info.height as usize) {
        for x in x0..(x0 + w).min(info.width as usize) {
            let i = (y * info.width as usize + x) * channels;
            colours.insert([buf[i], buf[i + 1], buf[i + 2]]);
        }
    }
    colours.len()
}

#[test]
fn the_page_runs_readme_s_demo_task_step_by_step_in_chromium() {
    let Some(chromium) = chromium() else {
        return;
    };
    let goal = "warm an apple and leave it on the table";
    let scene_llm = demo_of("scene-llm", goal);
    let oracle = demo_of("oracle", goal);
    let dir = tempfile::tempdir().unwrap();
    let server = Server::start(&dir.path().join("out"), &[]);
    let url = format!("http://{}/", server.addr);
    let mut b = Browser::open(&chromium, &dir.path().join("profile"), &url);
    let long = Duration::from_secs(600);
    b.wait_for(
        "the task list",
        "document.querySelectorAll('#tasks li').length > 1",
        long,
    );
    b.type_into("#search", "Apple-None-DiningTable-26");
    b.wait_for(
        "the search",
        "document.querySelectorAll('#tasks li').length === 1",
        long,
    );
    b.click("#tasks li");
    b.wait_for(
        "the annotations",
        "document.querySelectorAll('#repeat option').length === 3",
        long,
    );
    b.eval("(() => { const s = document.getElementById('repeat'); s.value = '1'; s.dispatchEvent(new Event('change')); })()");
    b.wait_for(
        "the start frame",
        "document.getElementById('start-frame').complete && document.getElementById('start-frame').naturalWidth > 0",
        long,
    );
    assert_eq!(b.count("#goals li"), 3);
    // The annotation's own words: nothing to warn about.
    assert_eq!(
        b.eval("document.getElementById('notice').hidden"),
        json!(true)
    );
    b.type_into("#instruction", goal);
    // Its own words: the page says what success is judged on.
    let notice = b.eval("document.getElementById('notice').hidden ? '' : document.getElementById('notice').textContent");
    assert!(
        notice
            .as_str()
            .unwrap()
            .contains("judged on the task this scene came from"),
        "{notice}"
    );
    b.click("#step");
    b.wait_for(
        "the first step",
        "document.querySelectorAll('.steps li.done, .steps li.failed').length === 1",
        long,
    );
    // Step advances exactly one high-level step: nothing more comes while it waits.
    std::thread::sleep(Duration::from_secs(2));
    assert_eq!(b.count(".steps li"), 1);
    let first = b.eval("document.querySelector('.steps li .next b').textContent");
    assert_eq!(first, scene_llm.first_step.as_str());
    b.wait_for(
        "the step's four pictures",
        "[...document.querySelectorAll('.frames img')].every((i) => i.complete && i.naturalWidth > 0)",
        long,
    );
    let rects = b.eval(
        "[...document.querySelectorAll('.frames img')].map((i) => { const r = i.getBoundingClientRect(); \
         return [r.x, r.y, r.width, r.height]; })",
    );
    let shots = std::env::var_os("SCENE_LLM_SCREENSHOTS")
        .map_or_else(|| dir.path().to_path_buf(), std::path::PathBuf::from);
    let png = b.screenshot(&shots.join("serve-step.png"), false);
    // The built-in simulator shades flat: a blank picture is one colour, a frame a few dozen.
    for (rect, least) in rects.as_array().unwrap().iter().zip([10, 10, 5, 4]) {
        let n = colours_in(&png, rect);
        assert!(n >= least, "a picture at {rect} shows {n} colours");
    }
    b.click("#run");
    b.wait_for(
        "the end",
        "document.querySelector('.result').textContent.length > 0",
        long,
    );
    let result = b.eval("document.querySelector('.result').textContent");
    scene_llm.check(result.as_str().unwrap());
    assert_eq!(b.count(".steps li") as usize, scene_llm.steps);
    b.screenshot(&shots.join("serve-end.png"), true);
    // The link opens the episode in the viewer.
    let href = b.eval("document.querySelector('.result a.view').getAttribute('href')");
    let view = href
        .as_str()
        .unwrap()
        .split('#')
        .next()
        .unwrap()
        .to_string();
    let (status, html) = http(&server.addr, "GET", &view, b"");
    assert_eq!(status, 200);
    assert!(String::from_utf8_lossy(&html).contains("scene-llm viewer"));
    // Reset, then the two planners side by side on the same words.
    b.click("#reset");
    assert_eq!(b.count(".column"), 0);
    b.click("#compare");
    b.eval("document.getElementById('planner2').value = 'oracle'");
    b.click("#run");
    b.wait_for(
        "both ends",
        "[...document.querySelectorAll('.result')].filter((r) => r.textContent.length > 0).length === 2",
        long,
    );
    let columns = b.eval(
        "[...document.querySelectorAll('.column')].map((c) => [c.querySelector('h2').firstChild.textContent, \
         c.querySelector('.result').textContent, c.querySelectorAll('.steps li').length])",
    );
    let columns = columns.as_array().unwrap();
    assert_eq!(columns.len(), 2);
    for (column, want) in columns.iter().zip([&scene_llm, &oracle]) {
        assert_eq!(column[0], want.planner.as_str());
        want.check(column[1].as_str().unwrap());
        assert_eq!(column[2], want.steps);
    }
}

/// What `scene-llm demo` prints for README's demo task (repeat 1) in `goal`'s words.
struct Demo {
    planner: String,
    first_step: String,
    steps: usize,
    /// "SUCCESS: 3/3 goal conditions, 52 steps, 1 failed actions (stop)"
    verdict: String,
}

fn demo_of(planner: &str, goal: &str) -> Demo {
    let out = Command::new(env!("CARGO_BIN_EXE_scene-llm"))
        .args([
            "demo",
            "--task",
            DEMO_TASK,
            "--repeat",
            "1",
            "--goal",
            goal,
            "--planner",
            planner,
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    Demo {
        planner: planner.to_string(),
        first_step: text
            .lines()
            .find_map(|l| l.trim().strip_prefix("Next-step: "))
            .unwrap()
            .to_string(),
        steps: text.matches("Next-step:").count(),
        verdict: text
            .lines()
            .find(|l| l.starts_with("SUCCESS:") || l.starts_with("FAILURE:"))
            .unwrap()
            .to_string(),
    }
}

impl Demo {
    /// The page's result line says what the demo's verdict says.
    fn check(&self, result: &str) {
        let (head, rest) = self.verdict.split_once(": ").unwrap();
        let conditions = rest.split(' ').next().unwrap();
        let actions = rest.split(", ").nth(1).unwrap().trim_end_matches(" steps");
        let ended = rest.rsplit_once('(').unwrap().1.trim_end_matches(')');
        let want = format!(
            "{head}: {conditions} goal conditions, {} steps, {actions} actions",
            self.steps
        );
        assert!(
            result.starts_with(&want),
            "{result} against {}",
            self.verdict
        );
        assert!(result.contains(&format!("({ended})")), "{result}");
        assert!(
            result.contains("judged on the scene's own task"),
            "{result}"
        );
    }
}
