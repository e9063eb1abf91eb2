//! `view --serve`: the viewer folder over HTTP on loopback (tokio), for browsers or set-ups
//! that will not open `file://`. GET and HEAD only, and only files inside the folder: a path
//! with `..`, or one that resolves (through a link) outside the folder, is refused.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use tokio::net::TcpStream;

use crate::http::{percent_decode, read_request, respond, respond_with, BadRequest};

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
    crate::http::serve_forever(addr, "--serve", |at| {
        ready(at);
        move |stream| {
            let root = root.clone();
            // A client that hangs up mid-request is its own business.
            async move {
                let _ = answer(stream, &root).await;
            }
        }
    })
}

async fn answer(mut stream: TcpStream, root: &Path) -> std::io::Result<()> {
    let request = match read_request(&mut stream, 0).await {
        Ok(r) => r,
        Err(BadRequest::Io(e)) => return Err(e),
        Err(_) => return respond(&mut stream, 400, "text/plain", b"bad request\n", true).await,
    };
    let method = request.method.as_str();
    let with_body = method != "HEAD";
    if method != "GET" && method != "HEAD" {
        return respond_with(
            &mut stream,
            405,
            "text/plain",
            "Allow: GET, HEAD\r\n",
            b"only GET and HEAD\n",
            true,
        )
        .await;
    }
    match resolve(root, &request.path) {
        Resolved::File(path) => serve_file(&mut stream, &path, with_body).await,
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

/// A file found by [`resolve`], or 404 if it cannot be read.
pub(crate) async fn serve_file(
    stream: &mut TcpStream,
    path: &Path,
    with_body: bool,
) -> std::io::Result<()> {
    match tokio::fs::read(path).await {
        Ok(bytes) => respond(stream, 200, content_type(path), &bytes, with_body).await,
        Err(_) => respond(stream, 404, "text/plain", b"not found\n", with_body).await,
    }
}

#[derive(Debug, PartialEq)]
pub(crate) enum Resolved {
    File(PathBuf),
    Outside,
    Missing,
}

/// The file a request target names inside `root` (canonical).
pub(crate) fn resolve(root: &Path, target: &str) -> Resolved {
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

pub(crate) fn content_type(path: &Path) -> &'static str {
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
