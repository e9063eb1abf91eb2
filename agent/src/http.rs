//! The little HTTP/1.1 that both loopback servers speak (`view --serve`, `serve`): one request
//! per connection, a head of at most [`MAX_HEAD`] bytes, a body of at most what the caller
//! allows, sent with `Content-Length`.

use std::future::Future;
use std::net::SocketAddr;

use anyhow::Context;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

/// Longest request head read (a browser's is under 2 kB).
pub const MAX_HEAD: usize = 16 * 1024;

/// One request: its method, its target's path (still percent-encoded) and query, the headers
/// the servers read, and its body.
#[derive(Debug)]
pub struct Request {
    pub method: String,
    pub path: String,
    pub query: String,
    pub host: Option<String>,
    pub content_type: Option<String>,
    pub body: Vec<u8>,
}

/// Why a request could not be read; each becomes a response of its own (none for `Io`).
#[derive(Debug)]
pub enum BadRequest {
    /// 400 with this text.
    Malformed(String),
    /// 413: the body announced is larger than the limit (`None`: than any number).
    TooLarge {
        announced: Option<u64>,
        limit: usize,
    },
    /// 411: a body without `Content-Length` (chunked).
    NoLength,
    /// The client went away or the socket failed.
    Io(std::io::Error),
}

impl From<std::io::Error> for BadRequest {
    fn from(e: std::io::Error) -> BadRequest {
        BadRequest::Io(e)
    }
}

/// Listen on `addr` until the process ends: `bound` gets the bound address (port 0 picks a
/// free one) and gives the handler each connection is answered by, on a task of its own.
/// `flag` names the option in the error when the address cannot be had.
pub fn serve_forever<H, F>(
    addr: &str,
    flag: &str,
    bound: impl FnOnce(SocketAddr) -> H,
) -> anyhow::Result<()>
where
    H: Fn(TcpStream) -> F,
    F: Future<Output = ()> + Send + 'static,
{
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .enable_time()
        .build()
        .context("starting the HTTP server's runtime")?;
    runtime.block_on(async move {
        let listener = TcpListener::bind(addr)
            .await
            .with_context(|| format!("{flag} {addr}: cannot listen there"))?;
        let handle = bound(listener.local_addr()?);
        loop {
            tokio::spawn(handle(accept(&listener).await));
        }
    })
}

/// The next connection. A failed accept (no file descriptors left, a connection aborted before
/// it was taken) waits a moment and tries again: the server goes on serving the others.
pub async fn accept(listener: &TcpListener) -> TcpStream {
    loop {
        match listener.accept().await {
            Ok((stream, _)) => return stream,
            Err(e) => {
                eprintln!("accepting a connection: {e}; trying again");
                tokio::time::sleep(std::time::Duration::from_millis(100)).await;
            }
        }
    }
}

/// Reads one request from `stream`, refusing a body over `max_body` bytes before reading it.
pub async fn read_request(stream: &mut TcpStream, max_body: usize) -> Result<Request, BadRequest> {
    let mut data = Vec::new();
    let mut buf = [0u8; 4096];
    let end = loop {
        if let Some(i) = data.windows(4).position(|w| w == b"\r\n\r\n") {
            break i;
        }
        if data.len() > MAX_HEAD {
            return Err(BadRequest::Malformed(format!(
                "the request head is over {MAX_HEAD} bytes"
            )));
        }
        let n = stream.read(&mut buf).await?;
        if n == 0 {
            return Err(BadRequest::Malformed(
                "the request ended inside its head".into(),
            ));
        }
        data.extend_from_slice(&buf[..n]);
    };
    let head = String::from_utf8_lossy(&data[..end]).into_owned();
    let mut lines = head.split("\r\n");
    let line = lines.next().unwrap_or_default();
    // A bare CR or LF, or any other control character, would reach the headers written back.
    if line.chars().any(char::is_control) {
        return Err(BadRequest::Malformed(
            "a control character in the request line".into(),
        ));
    }
    let mut parts = line.split(' ');
    let (method, target) = match (parts.next(), parts.next(), parts.next()) {
        (Some(m), Some(t), Some(v)) if !m.is_empty() && v.starts_with("HTTP/1.") => (m, t),
        _ => {
            return Err(BadRequest::Malformed(format!(
                "not an HTTP/1 request line: {line:?}"
            )))
        }
    };
    let mut length: Option<u64> = None;
    let (mut host, mut content_type) = (None, None);
    for header in lines {
        let Some((name, value)) = header.split_once(':') else {
            return Err(BadRequest::Malformed(format!(
                "a header without ':': {header:?}"
            )));
        };
        if name.is_empty() || name.contains(char::is_whitespace) {
            return Err(BadRequest::Malformed(format!(
                "a malformed header name: {name:?}"
            )));
        }
        let value = value.trim();
        if name.eq_ignore_ascii_case("content-length") {
            if value.is_empty() || !value.bytes().all(|b| b.is_ascii_digit()) {
                return Err(BadRequest::Malformed(format!(
                    "Content-Length {value:?} is not a number"
                )));
            }
            let n = value.parse::<u64>().map_err(|_| BadRequest::TooLarge {
                announced: None,
                limit: max_body,
            })?;
            if length.is_some_and(|l| l != n) {
                return Err(BadRequest::Malformed(
                    "two different Content-Lengths".into(),
                ));
            }
            length = Some(n);
        } else if name.eq_ignore_ascii_case("transfer-encoding") {
            return Err(BadRequest::NoLength);
        } else if name.eq_ignore_ascii_case("host") {
            host = Some(value.to_string());
        } else if name.eq_ignore_ascii_case("content-type") {
            content_type = Some(value.to_string());
        }
    }
    let length = length.unwrap_or(0);
    if length > max_body as u64 {
        return Err(BadRequest::TooLarge {
            announced: Some(length),
            limit: max_body,
        });
    }
    // At most `max_body`, which is a usize.
    let length = length as usize;
    let mut body = data[end + 4..].to_vec();
    while body.len() < length {
        let n = stream.read(&mut buf).await?;
        if n == 0 {
            return Err(BadRequest::Malformed(format!(
                "the body ended after {} of its {length} bytes",
                body.len()
            )));
        }
        body.extend_from_slice(&buf[..n]);
    }
    body.truncate(length);
    let (path, query) = target.split_once('?').unwrap_or((target, ""));
    Ok(Request {
        method: method.to_string(),
        path: path.to_string(),
        query: query.split('#').next().unwrap_or("").to_string(),
        host,
        content_type,
        body,
    })
}

/// After answering a request whose body was not read: read and drop what the client still
/// sends (up to 1 MB, for up to 2 s), so that closing does not reset the connection before the
/// client has read the answer.
pub async fn drain(stream: &mut TcpStream) {
    let mut buf = [0u8; 8192];
    let mut left: usize = 1 << 20;
    let deadline = tokio::time::Instant::now() + std::time::Duration::from_secs(2);
    while left > 0 {
        match tokio::time::timeout_at(deadline, stream.read(&mut buf)).await {
            Ok(Ok(n)) if n > 0 => left = left.saturating_sub(n),
            _ => break,
        }
    }
}

/// The value of `key` in a query string (`+` is a space), percent-decoded.
pub fn query_param(query: &str, key: &str) -> Option<String> {
    query.split('&').find_map(|pair| {
        let (k, v) = pair.split_once('=').unwrap_or((pair, ""));
        (percent_decode(&k.replace('+', " "))? == key)
            .then(|| percent_decode(&v.replace('+', " ")))
            .flatten()
    })
}

/// `%XX` escapes decoded; `None` for a broken escape or bytes that are not UTF-8.
pub fn percent_decode(s: &str) -> Option<String> {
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

fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        302 => "Found",
        400 => "Bad Request",
        403 => "Forbidden",
        404 => "Not Found",
        405 => "Method Not Allowed",
        408 => "Request Timeout",
        409 => "Conflict",
        411 => "Length Required",
        413 => "Content Too Large",
        415 => "Unsupported Media Type",
        503 => "Service Unavailable",
        _ => "Internal Server Error",
    }
}

/// A whole response; `extra` holds further header lines, each ending in `\r\n`. The
/// connection closes after it.
pub async fn respond_with(
    stream: &mut TcpStream,
    status: u16,
    kind: &str,
    extra: &str,
    body: &[u8],
    with_body: bool,
) -> std::io::Result<()> {
    let head = format!(
        "HTTP/1.1 {status} {}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\n{extra}\
         Cache-Control: no-cache\r\nConnection: close\r\n\r\n",
        reason(status),
        body.len()
    );
    stream.write_all(head.as_bytes()).await?;
    if with_body {
        stream.write_all(body).await?;
    }
    stream.shutdown().await
}

/// [`respond_with`] without further headers.
pub async fn respond(
    stream: &mut TcpStream,
    status: u16,
    kind: &str,
    body: &[u8],
    with_body: bool,
) -> std::io::Result<()> {
    respond_with(stream, status, kind, "", body, with_body).await
}

/// The head of a server-sent event stream; events follow until the connection closes.
pub async fn start_event_stream(stream: &mut TcpStream) -> std::io::Result<()> {
    stream
        .write_all(
            b"HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nCache-Control: no-cache\r\n\
              Connection: close\r\n\r\n",
        )
        .await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn query_values_are_decoded() {
        let q = "task=pick%2Fa+b&repeat=1&empty=&flag";
        assert_eq!(query_param(q, "task").as_deref(), Some("pick/a b"));
        assert_eq!(query_param(q, "repeat").as_deref(), Some("1"));
        assert_eq!(query_param(q, "empty").as_deref(), Some(""));
        assert_eq!(query_param(q, "flag").as_deref(), Some(""));
        assert_eq!(query_param(q, "missing"), None);
        assert_eq!(query_param("x=%zz", "x"), None);
        assert_eq!(percent_decode("%41%7e"), Some("A~".into()));
    }
}
