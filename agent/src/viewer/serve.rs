//! `view --serve`: the viewer folder over HTTP on loopback (tokio), for browsers or set-ups
//! that will not open `file://`. GET and HEAD only, and only files inside the folder: a path
//! with `..`, or one that resolves (through a link) outside the folder, is refused.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

/// Longest request head read (a browser's is under 2 kB).
const MAX_HEAD: usize = 16 * 1024;

/// Serve `root` on `addr` until the process ends; `ready` gets the bound address (port 0
/// picks a free one).
pub fn serve(root: &Path, addr: &str, ready: impl FnOnce(SocketAddr)) -> Result<()> {
    let root = std::fs::canonicalize(root)
        .with_context(|| format!("--serve: the viewer folder {}", root.display()))?;
    anyhow::ensure!(
        root.join("index.html").is_file(),
        "--serve: {} holds no index.html; write a viewer there first (--logs or --results)",
        root.display()
    );
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .build()
        .context("starting the HTTP server's runtime")?;
    runtime.block_on(async move {
        let listener = TcpListener::bind(addr)
            .await
            .with_context(|| format!("--serve {addr}: cannot listen there"))?;
        ready(listener.local_addr()?);
        loop {
            let (stream, _) = listener.accept().await?;
            let root = root.clone();
            tokio::spawn(async move {
                // A client that hangs up mid-request is its own business.
                let _ = answer(stream, &root).await;
            });
        }
    })
}

async fn answer(mut stream: TcpStream, root: &Path) -> std::io::Result<()> {
    let mut head = Vec::new();
    let mut buf = [0u8; 2048];
    while !head.windows(4).any(|w| w == b"\r\n\r\n") {
        let n = stream.read(&mut buf).await?;
        if n == 0 || head.len() + n > MAX_HEAD {
            return respond(&mut stream, 400, "text/plain", b"bad request\n", true).await;
        }
        head.extend_from_slice(&buf[..n]);
    }
    let line = head.split(|&b| b == b'\r').next().unwrap_or_default();
    let line = String::from_utf8_lossy(line);
    let mut parts = line.split(' ');
    let (method, target) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    let with_body = method != "HEAD";
    if method != "GET" && method != "HEAD" {
        return respond(&mut stream, 405, "text/plain", b"only GET and HEAD\n", true).await;
    }
    match resolve(root, target) {
        Resolved::File(path) => match tokio::fs::read(&path).await {
            Ok(bytes) => respond(&mut stream, 200, content_type(&path), &bytes, with_body).await,
            Err(_) => respond(&mut stream, 404, "text/plain", b"not found\n", with_body).await,
        },
        Resolved::Outside => {
            respond(
                &mut stream,
                403,
                "text/plain",
                b"outside the viewer\n",
                with_body,
            )
            .await
        }
        Resolved::Missing => {
            respond(&mut stream, 404, "text/plain", b"not found\n", with_body).await
        }
    }
}

#[derive(Debug, PartialEq)]
enum Resolved {
    File(PathBuf),
    Outside,
    Missing,
}

/// The file a request target names inside `root` (canonical).
fn resolve(root: &Path, target: &str) -> Resolved {
    let path = target.split(['?', '#']).next().unwrap_or("");
    let Some(rest) = path.strip_prefix('/') else {
        return Resolved::Outside;
    };
    let Some(decoded) = percent_decode(rest) else {
        return Resolved::Missing;
    };
    let mut at = root.to_path_buf();
    for part in decoded.split('/') {
        match part {
            "" | "." => {}
            ".." => return Resolved::Outside,
            p if p.contains('\\') || p.contains('\0') => return Resolved::Outside,
            p => at.push(p),
        }
    }
    if at.is_dir() {
        at.push("index.html");
    }
    match std::fs::canonicalize(&at) {
        Ok(real) if real.starts_with(root) && real.is_file() => Resolved::File(real),
        Ok(real) if !real.starts_with(root) => Resolved::Outside,
        _ => Resolved::Missing,
    }
}

fn percent_decode(s: &str) -> Option<String> {
    let bytes = s.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' {
            let hex = std::str::from_utf8(bytes.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

fn content_type(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()) {
        Some("html") => "text/html; charset=utf-8",
        Some("js") => "text/javascript; charset=utf-8",
        Some("css") => "text/css; charset=utf-8",
        Some("png") => "image/png",
        Some("gif") => "image/gif",
        Some("json") => "application/json",
        _ => "application/octet-stream",
    }
}

async fn respond(
    stream: &mut TcpStream,
    status: u16,
    kind: &str,
    body: &[u8],
    with_body: bool,
) -> std::io::Result<()> {
    let reason = match status {
        200 => "OK",
        400 => "Bad Request",
        403 => "Forbidden",
        404 => "Not Found",
        _ => "Method Not Allowed",
    };
    let allow = if status == 405 {
        "Allow: GET, HEAD\r\n"
    } else {
        ""
    };
    let head = format!(
        "HTTP/1.1 {status} {reason}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\n{allow}\
         Cache-Control: no-cache\r\nConnection: close\r\n\r\n",
        body.len()
    );
    stream.write_all(head.as_bytes()).await?;
    if with_body {
        stream.write_all(body).await?;
    }
    stream.shutdown().await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_resolve_inside_the_folder_only() {
        let dir = tempfile::tempdir().unwrap();
        let root = std::fs::canonicalize(dir.path()).unwrap();
        std::fs::write(root.join("index.html"), "x").unwrap();
        std::fs::create_dir(root.join("frames")).unwrap();
        std::fs::write(root.join("frames").join("a~2Fb.png"), "p").unwrap();
        let outside = tempfile::tempdir().unwrap();
        std::fs::write(outside.path().join("secret"), "s").unwrap();
        #[cfg(unix)]
        std::os::unix::fs::symlink(outside.path(), root.join("link")).unwrap();
        assert_eq!(resolve(&root, "/"), Resolved::File(root.join("index.html")));
        assert_eq!(
            resolve(&root, "/frames/a~2Fb.png?x=1#y"),
            Resolved::File(root.join("frames").join("a~2Fb.png"))
        );
        assert_eq!(
            resolve(&root, "/frames/a%7E2Fb.png"),
            Resolved::File(root.join("frames").join("a~2Fb.png"))
        );
        assert_eq!(resolve(&root, "/../secret"), Resolved::Outside);
        assert_eq!(
            resolve(&root, "/frames/%2e%2e/%2e%2e/secret"),
            Resolved::Outside
        );
        assert_eq!(
            resolve(&root, "/frames/..%2F..%2Fsecret"),
            Resolved::Outside
        );
        assert_eq!(resolve(&root, "http://x/index.html"), Resolved::Outside);
        #[cfg(unix)]
        assert_eq!(resolve(&root, "/link/secret"), Resolved::Outside);
        assert_eq!(resolve(&root, "/nothing.png"), Resolved::Missing);
        assert_eq!(resolve(&root, "/%zz"), Resolved::Missing);
    }
}
