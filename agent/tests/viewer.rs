//! `scene-llm view`: the files it writes checked against the logs and results they come from,
//! and the page itself in a real browser (Debian's headless Chromium), with a deep link.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;
use common::chromium;

fn scene_llm() -> Command {
    Command::new(env!("CARGO_BIN_EXE_scene-llm"))
}

fn ok(o: Output) -> String {
    let t = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(o.status.success(), "{t}");
    t
}

/// The JSON a data script hands to the page: `(…)["key"] = JSON;`.
fn data_of(path: &Path, key: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap();
    let prefix = format!(
        "(window.SCENE_LLM_DATA = window.SCENE_LLM_DATA || {{}})[{}] = ",
        serde_json::to_string(key).unwrap()
    );
    let json = text
        .strip_prefix(&prefix)
        .and_then(|t| t.trim_end().strip_suffix(';'))
        .unwrap_or_else(|| panic!("{} is not a data script for {key}", path.display()));
    serde_json::from_str(json).unwrap()
}

fn jsonl(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Three oracle episodes with logs, and their viewer.
fn viewer(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let (logs, results, out) = (dir.join("L"), dir.join("r.jsonl"), dir.join("V"));
    ok(scene_llm()
        .args([
            "eval",
            "--planner",
            "oracle",
            "--sample",
            "3",
            "--seed",
            "4",
        ])
        .args(["--workers", "1", "--logs"])
        .arg(&logs)
        .arg("--results")
        .arg(&results)
        .output()
        .unwrap());
    let said = ok(scene_llm()
        .args(["view", "--logs"])
        .arg(&logs)
        .arg("--results")
        .arg(&results)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap());
    assert!(said.contains("3 episodes (3 with their steps)"), "{said}");
    (logs, results, out)
}

#[test]
fn the_viewer_holds_each_logged_episode_as_its_log_has_it() {
    let dir = tempfile::tempdir().unwrap();
    let (logs, results, out) = viewer(dir.path());
    for f in ["index.html", "viewer.js", "viewer.css", "index.js"] {
        assert!(out.join(f).is_file(), "no {f}");
    }
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    // Loaded by <script src>, which file:// allows; nothing from the network.
    assert!(html.contains("<script src=\"index.js\">") && !html.contains("http"));
    let index = data_of(&out.join("index.js"), "index");
    let rows = index["episodes"].as_array().unwrap();
    let results = jsonl(&results);
    assert_eq!(rows.len(), results.len() - 1);
    let mut interactions = 0;
    for log in std::fs::read_dir(&logs).unwrap() {
        let log = log.unwrap().path();
        if log.file_name().unwrap() == "run.json" {
            continue;
        }
        let lines = jsonl(&log);
        let result = &lines.last().unwrap()["result"];
        let id = log
            .file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .trim_end_matches(".jsonl")
            .replace('%', "~");
        let row = rows.iter().find(|r| r["id"] == id.as_str()).unwrap();
        assert_eq!(row["success"], result["success"]);
        assert_eq!(row["logged"], true);
        let ep = data_of(
            &out.join("episodes").join(format!("{id}.js")),
            &format!("episode:{id}"),
        );
        assert_eq!(ep["goal"], lines[0]["goal_instruction"]);
        assert_eq!(ep["result"], *result);
        assert_eq!(ep["mismatches"].as_array().unwrap().len(), 0);
        let steps: Vec<&serde_json::Value> = lines.iter().filter(|l| l["kind"] == "step").collect();
        let ep_steps = ep["steps"].as_array().unwrap();
        assert_eq!(ep_steps.len(), steps.len());
        for (s, l) in ep_steps.iter().zip(&steps) {
            assert_eq!(s["saw"], l["saw"]);
            let plan = &ep["plan"][s["plan"].as_u64().unwrap() as usize];
            assert_eq!(plan["step"], l["high_level_step"]);
        }
        // The plan is the log's high-level steps, in order, each with its failure.
        let high: Vec<(&serde_json::Value, &serde_json::Value)> = lines
            .iter()
            .filter(|l| l["kind"] == "high_level")
            .map(|l| (&l["step"], &l["failure"]))
            .collect();
        let plan: Vec<(&serde_json::Value, &serde_json::Value)> = ep["plan"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| (&p["step"], &p["failure"]))
            .collect();
        assert_eq!(plan, high);
        // One frame of each kind per step and one at the end; a mask at each interaction
        // whose object is in view.
        let frames = out.join("frames").join(&id);
        for k in 0..=steps.len() {
            for kind in ["rgb", "depth", "seg"] {
                assert!(
                    frames.join(format!("{kind}_{k:04}.png")).is_file(),
                    "{kind} {k}"
                );
            }
        }
        assert!(!frames
            .join(format!("rgb_{:04}.png", steps.len() + 1))
            .exists());
        for (k, s) in ep_steps.iter().enumerate() {
            let mask = frames.join(format!("mask_{k:04}.png"));
            assert_eq!(s["mask"].as_bool().unwrap(), mask.exists(), "step {k}");
            if s["object"].is_string() && s["failure"].is_null() {
                // A successful interaction had its object in view: the mask marks it.
                assert!(mask.exists(), "no mask at the interaction of step {k}");
                interactions += 1;
            }
        }
    }
    assert!(interactions > 0, "the oracle interacted with nothing");
}

/// Decoded RGB(A) pixels of a PNG, as RGB.
fn pixels(path: &Path) -> (usize, usize, Vec<[u8; 3]>) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let step = info.color_type.samples();
    let px = buf[..info.buffer_size()]
        .chunks(step)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    (info.width as usize, info.height as usize, px)
}

/// Where the frame `small` appears whole in `big`, pixel for pixel (within a few levels of
/// colour management) except where `tinted` (an overlay's pixels: at least half of them must
/// differ from the frame there), if anywhere.
fn find(
    big: &(usize, usize, Vec<[u8; 3]>),
    small: &(usize, usize, Vec<[u8; 3]>),
    tinted: &[bool],
) -> Option<(usize, usize)> {
    let (bw, bh, b) = big;
    let (sw, sh, s) = small;
    let close = |p: [u8; 3], q: [u8; 3]| p.iter().zip(q).all(|(a, b)| a.abs_diff(b) <= 6);
    let skip = |px: usize, py: usize| tinted.get(py * sw + px).copied().unwrap_or(false);
    // Probes below the panel's label, off the overlay.
    let probes: Vec<(usize, usize)> = (0..400)
        .map(|i| ((i * 37) % sw, 24 + (i * 53) % (sh - 24)))
        .filter(|&(px, py)| !skip(px, py))
        .take(24)
        .collect();
    let plain = (0..sw * sh).filter(|&i| !skip(i % sw, i / sw)).count();
    let overlay = sw * sh - plain;
    for y in 0..=bh.saturating_sub(*sh) {
        for x in 0..=bw.saturating_sub(*sw) {
            let at = |px: usize, py: usize| close(b[(y + py) * bw + x + px], s[py * sw + px]);
            if probes.iter().all(|&(px, py)| at(px, py)) {
                let (mut same, mut changed) = (0, 0);
                for py in 0..*sh {
                    for px in 0..*sw {
                        match (skip(px, py), at(px, py)) {
                            (false, true) => same += 1,
                            (true, false) => changed += 1,
                            _ => {}
                        }
                    }
                }
                if same * 100 >= plain * 98 && changed * 2 >= overlay {
                    return Some((x, y));
                }
            }
        }
    }
    None
}

/// The pixels an RGBA overlay covers (alpha > 0).
fn covered(path: &Path) -> Vec<bool> {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgba);
    buf[..info.buffer_size()]
        .chunks(4)
        .map(|c| c[3] > 0)
        .collect()
}

fn browse(chromium: &Path, profile: &Path, url: &str, what: &[&str]) -> Output {
    Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-dev-shm-usage",
            "--hide-scrollbars",
            "--window-size=1280,900",
            "--virtual-time-budget=5000",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(what)
        .arg(url)
        .output()
        .unwrap()
}

#[test]
fn the_viewer_opens_in_a_real_browser_at_a_deep_link() {
    let Some(chromium) = chromium() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let (_, _, out) = viewer(dir.path());
    let index = data_of(&out.join("index.js"), "index");
    // The episode with the most steps, at a step past its first high-level step.
    let (id, ep) = index["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let id = r["id"].as_str().unwrap().to_string();
            let ep = data_of(
                &out.join("episodes").join(format!("{id}.js")),
                &format!("episode:{id}"),
            );
            (id, ep)
        })
        .max_by_key(|(_, ep)| ep["steps"].as_array().unwrap().len())
        .unwrap();
    let n = ep["steps"].as_array().unwrap().len();
    let step = n / 2;
    let url = format!(
        "file://{}#episode={id}&step={step}",
        out.join("index.html").display()
    );
    let profile = dir.path().join("profile");
    let dom = browse(&chromium, &profile, &url, &["--dump-dom"]);
    let dom = String::from_utf8_lossy(&dom.stdout).to_string();
    let escape = |s: &str| {
        s.replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;")
    };
    let goal = escape(ep["goal"].as_str().unwrap());
    assert!(
        dom.contains(&format!("id=\"goal\">{goal}<")),
        "no goal in {dom}"
    );
    assert!(
        dom.contains(&format!("id=\"step-counter\">step {step} / {n}<")),
        "{dom}"
    );
    for p in ep["plan"].as_array().unwrap() {
        let s = escape(p["step"].as_str().unwrap());
        assert!(
            dom.contains(&format!(">{s}</span>")),
            "plan step {s} missing"
        );
    }
    // The current plan step is the one the deep-linked step serves: exactly one plan item is
    // highlighted, and it names that step.
    let p = ep["steps"][step]["plan"].as_u64().unwrap() as usize;
    let current = escape(ep["plan"][p]["step"].as_str().unwrap());
    let items: Vec<&str> = dom.split("<li class=\"").skip(1).collect();
    let highlighted: Vec<&&str> = items
        .iter()
        .filter(|i| {
            i.split('"')
                .next()
                .unwrap()
                .split(' ')
                .any(|c| c == "current")
        })
        .filter(|i| i.contains("<span class=\"hl\""))
        .collect();
    assert_eq!(highlighted.len(), 1, "{highlighted:?}");
    assert!(
        highlighted[0].contains(&format!("\">{current}</span>")),
        "the plan step of step {step} is not highlighted: {}",
        highlighted[0]
    );

    // Screenshots: the three frame panels show the step's frames, pixel for pixel; at an
    // interaction the RGB panel is tinted where the mask marks the object, and only there.
    let masked = ep["steps"]
        .as_array()
        .unwrap()
        .iter()
        .position(|s| s["mask"] == true)
        .expect("the oracle's longest episode interacts");
    let frames = out.join("frames").join(&id);
    for (k, at) in [
        (step, url.clone()),
        (
            masked,
            url.replace(&format!("step={step}"), &format!("step={masked}")),
        ),
    ] {
        let shot = dir.path().join(format!("shot{k}.png"));
        let run = browse(
            &chromium,
            &profile,
            &at,
            &[&format!("--screenshot={}", shot.display())],
        );
        assert!(shot.is_file(), "{}", String::from_utf8_lossy(&run.stderr));
        if let Ok(keep) = std::env::var("SCENE_LLM_VIEWER_SCREENSHOT") {
            std::fs::copy(&shot, format!("{keep}.{k}.png")).unwrap();
        }
        let big = pixels(&shot);
        for kind in ["rgb", "depth", "seg"] {
            let frame = pixels(&frames.join(format!("{kind}_{k:04}.png")));
            let distinct: std::collections::BTreeSet<[u8; 3]> = frame.2.iter().copied().collect();
            assert!(
                distinct.len() > 2,
                "{kind} frame {k} is nearly blank itself"
            );
            let mask = frames.join(format!("mask_{k:04}.png"));
            let tinted = if kind == "rgb" && mask.exists() {
                covered(&mask)
            } else {
                Vec::new()
            };
            if k == masked && kind == "rgb" {
                assert!(!tinted.is_empty(), "no mask at step {k}");
            }
            assert!(
                find(&big, &frame, &tinted).is_some(),
                "the {kind} panel does not show frame {k} as it should"
            );
        }
    }
}

/// One request to a server on loopback; the status code and the body.
fn http(addr: &str, request: &str) -> (u16, Vec<u8>) {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.write_all(request.as_bytes()).unwrap();
    let mut answer = Vec::new();
    s.read_to_end(&mut answer).unwrap();
    let split = answer.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = String::from_utf8_lossy(&answer[..split]).to_string();
    let status = head.split(' ').nth(1).unwrap().parse().unwrap();
    (status, answer[split + 4..].to_vec())
}

#[test]
fn the_server_serves_the_folder_s_bytes_on_loopback_and_nothing_else() {
    let dir = tempfile::tempdir().unwrap();
    let (_, _, out) = viewer(dir.path());
    std::fs::write(dir.path().join("secret.txt"), "not yours").unwrap();
    let mut child = scene_llm()
        .args(["view", "--out"])
        .arg(&out)
        .args(["--serve", "127.0.0.1:0"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    let addr = line
        .split("http://")
        .nth(1)
        .and_then(|r| r.split('/').next())
        .unwrap_or_else(|| panic!("no URL in {line:?}"))
        .to_string();
    assert!(addr.starts_with("127.0.0.1:"), "{line}");
    let get = |path: &str| http(&addr, &format!("GET {path} HTTP/1.1\r\nHost: x\r\n\r\n"));
    for (path, file) in [
        ("/", "index.html"),
        ("/viewer.js", "viewer.js"),
        ("/index.js", "index.js"),
    ] {
        let (status, body) = get(path);
        assert_eq!(status, 200, "{path}");
        assert_eq!(body, std::fs::read(out.join(file)).unwrap(), "{path}");
    }
    // A frame by the URL the page uses (the episode's name percent-encoded).
    let episode = std::fs::read_dir(out.join("frames"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap();
    let name = episode.file_name().to_str().unwrap().replace('~', "%7E");
    let (status, body) = get(&format!("/frames/{name}/rgb_0000.png"));
    assert_eq!(status, 200);
    assert_eq!(
        body,
        std::fs::read(episode.path().join("rgb_0000.png")).unwrap()
    );
    let (status, body) = http(&addr, "HEAD /index.html HTTP/1.1\r\n\r\n");
    assert_eq!((status, body.len()), (200, 0));
    assert_eq!(get("/../secret.txt").0, 403);
    assert_eq!(get("/frames/%2E%2E/%2E%2E/secret.txt").0, 403);
    assert_eq!(get("/no-such.png").0, 404);
    assert_eq!(
        http(
            &addr,
            "POST /index.html HTTP/1.1\r\nContent-Length: 0\r\n\r\n"
        )
        .0,
        405
    );
    assert_eq!(http(&addr, "DELETE / HTTP/1.1\r\n\r\n").0, 405);
    child.kill().unwrap();
    child.wait().unwrap();
}

#[test]
fn an_episode_becomes_a_gif_and_a_demo_writes_its_own_viewer() {
    let dir = tempfile::tempdir().unwrap();
    let (logs, _, _) = viewer(dir.path());
    let out = dir.path().join("G");
    ok(scene_llm()
        .args(["view", "--gif", "--logs"])
        .arg(&logs)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap());
    let index = data_of(&out.join("index.js"), "index");
    for row in index["episodes"].as_array().unwrap() {
        let id = row["id"].as_str().unwrap();
        let ep = data_of(
            &out.join("episodes").join(format!("{id}.js")),
            &format!("episode:{id}"),
        );
        assert_eq!(ep["gif"], true);
        let file = std::fs::File::open(out.join("gifs").join(format!("{id}.gif"))).unwrap();
        let mut decoder = gif::DecodeOptions::new().read_info(file).unwrap();
        assert_eq!((decoder.width(), decoder.height()), (900, 310));
        let mut frames = 0;
        while decoder.read_next_frame().unwrap().is_some() {
            frames += 1;
        }
        // One frame per step and one at the end.
        assert_eq!(frames, ep["steps"].as_array().unwrap().len() + 1, "{id}");
    }

    let demo = dir.path().join("D");
    let said = ok(scene_llm()
        .args([
            "demo",
            "--planner",
            "oracle",
            "--task",
            "pick_heat_then_place_in_recep-Apple-None-DiningTable-26",
            "--goal",
            "warm an apple & leave it <on> the table",
            "--view",
        ])
        .arg(&demo)
        .output()
        .unwrap());
    assert!(said.contains("viewer: "), "{said}");
    let index = data_of(&demo.join("index.js"), "index");
    let rows = index["episodes"].as_array().unwrap();
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0]["goal"], "warm an apple & leave it <on> the table");
    let id = rows[0]["id"].as_str().unwrap();
    let ep = data_of(
        &demo.join("episodes").join(format!("{id}.js")),
        &format!("episode:{id}"),
    );
    assert_eq!(
        ep["result"]["success"], true,
        "the oracle solves the README's demo task"
    );
    assert!(demo.join("frames").join(id).join("rgb_0000.png").is_file());
}
