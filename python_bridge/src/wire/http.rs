//! ai2thor 2.1.0's transport: the Python side is an HTTP server, Unity the client. Unity POSTs
//! each result to `/train` as multipart form data and the response body is the next action
//! (docs/ai2thor.md §6.1). One persistent connection; bodies sized by `Content-Length`.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::time::Duration;

use crate::error::{BridgeError, Result};
use crate::wire::Field;

/// The form field name 2.1.0 expects for each frame.
fn part_name(field: Field) -> Option<&'static str> {
    match field {
        Field::Rgb => Some("image"),
        Field::Depth => Some("image_depth"),
        Field::Ids => Some("image_ids"),
        Field::Classes => Some("image_classes"),
        _ => None,
    }
}

/// A multipart body by the rules of 2.1.0's hand-written parser: it starts with CRLF, header
/// names are exactly `Content-Type` and `Content-disposition`, text parts carry a charset,
/// binary parts a filename.
pub fn multipart(
    boundary: &str,
    metadata: &[u8],
    token: &str,
    frames: &[(Field, Vec<u8>)],
) -> Vec<u8> {
    let size: usize = frames.iter().map(|(_, b)| b.len() + 200).sum();
    let mut body = Vec::with_capacity(metadata.len() + size + 400);
    let text = |body: &mut Vec<u8>, name: &str, value: &[u8]| {
        body.extend_from_slice(format!("\r\n--{boundary}\r\n").as_bytes());
        body.extend_from_slice(b"Content-Type: text/plain; charset=utf-8\r\n");
        body.extend_from_slice(
            format!("Content-disposition: form-data; name=\"{name}\"\r\n\r\n").as_bytes(),
        );
        body.extend_from_slice(value);
    };
    text(&mut body, "metadata", metadata);
    text(&mut body, "token", token.as_bytes());
    for (field, bytes) in frames {
        let Some(name) = part_name(*field) else {
            continue;
        };
        body.extend_from_slice(format!("\r\n--{boundary}\r\n").as_bytes());
        body.extend_from_slice(b"Content-Type: application/octet-stream\r\n");
        body.extend_from_slice(
            format!("Content-disposition: form-data; name=\"{name}\"; filename=\"{name}\"\r\n\r\n")
                .as_bytes(),
        );
        body.extend_from_slice(bytes);
    }
    body.extend_from_slice(format!("\r\n--{boundary}--\r\n").as_bytes());
    body
}

/// The connection to the Python side: kept alive (2.1.0's werkzeug), or opened again after a
/// response that says `Connection: close` (newer werkzeug, as ai2thor 5.x's WSGI server runs).
pub struct Client {
    host: String,
    port: u16,
    reader: BufReader<TcpStream>,
    writer: TcpStream,
    closed: bool,
}

impl Client {
    /// Connect, retrying briefly: the server thread may still be starting.
    pub fn connect(host: &str, port: u16) -> Result<Client> {
        let mut last = None;
        for _ in 0..50 {
            match TcpStream::connect((host, port)) {
                Ok(stream) => {
                    stream.set_nodelay(true).ok();
                    let writer = stream.try_clone().map_err(|source| BridgeError::Io {
                        what: format!("connecting to {host}:{port}"),
                        source,
                    })?;
                    return Ok(Client {
                        host: host.to_string(),
                        port,
                        reader: BufReader::with_capacity(1 << 16, stream),
                        writer,
                        closed: false,
                    });
                }
                Err(e) => {
                    last = Some(e);
                    std::thread::sleep(Duration::from_millis(100));
                }
            }
        }
        Err(BridgeError::Io {
            what: format!("connecting to {host}:{port}"),
            source: last.unwrap_or_else(|| std::io::Error::other("no attempt")),
        })
    }

    /// POST one result; returns the response body (the next action), which arrives only when
    /// the Python side calls `step()`: no read timeout.
    pub fn post(&mut self, boundary: &str, body: &[u8]) -> Result<Vec<u8>> {
        let io = |what: &str| {
            let what = what.to_string();
            move |source| BridgeError::Io { what, source }
        };
        if self.closed {
            *self = Client::connect(&self.host, self.port)?;
        }
        let head = format!(
            "POST /train HTTP/1.1\r\nHost: {}:{}\r\nContent-Type: multipart/form-data; boundary={boundary}\r\nContent-Length: {}\r\n\r\n",
            self.host,
            self.port,
            body.len()
        );
        self.writer
            .write_all(head.as_bytes())
            .map_err(io("sending a result"))?;
        self.writer
            .write_all(body)
            .map_err(io("sending a result"))?;
        self.writer.flush().map_err(io("sending a result"))?;

        let (body, close) = read_response(&mut self.reader)?;
        self.closed = close;
        Ok(body)
    }
}

/// Read one HTTP response: the body of a 200, and whether the server closes the connection.
/// Every length comes from outside and is bounded ([`MAX_LINE`], [`MAX_HEADERS`], [`MAX_BODY`]).
pub fn read_response(reader: &mut impl BufRead) -> Result<(Vec<u8>, bool)> {
    let io = |what: &str| {
        let what = what.to_string();
        move |source| BridgeError::Io { what, source }
    };
    let mut status = String::new();
    if read_line_bounded(reader, &mut status)? == 0 {
        return Err(BridgeError::Wire(
            "the Python side closed the connection".into(),
        ));
    }
    let code = status.split_whitespace().nth(1).unwrap_or("");
    let mut length: Option<usize> = None;
    let mut close = false;
    for n in 0.. {
        if n == MAX_HEADERS {
            return Err(BridgeError::Wire(format!(
                "response {:?} with more than {MAX_HEADERS} header lines",
                status.trim()
            )));
        }
        let mut line = String::new();
        if read_line_bounded(reader, &mut line)? == 0 {
            return Err(BridgeError::Wire(
                "the connection closed inside headers".into(),
            ));
        }
        let line = line.trim_end();
        if line.is_empty() {
            break;
        }
        if let Some((k, v)) = line.split_once(':') {
            if k.eq_ignore_ascii_case("content-length") {
                length = v.trim().parse().ok();
            }
            if k.eq_ignore_ascii_case("connection") && v.trim().eq_ignore_ascii_case("close") {
                close = true;
            }
        }
    }
    let length = length.ok_or_else(|| {
        BridgeError::Wire(format!(
            "response {:?} without Content-Length",
            status.trim()
        ))
    })?;
    if length > MAX_BODY {
        return Err(BridgeError::Wire(format!(
            "response {:?} claims a body of {length} bytes (more than {MAX_BODY})",
            status.trim()
        )));
    }
    let mut body = vec![0u8; length];
    reader
        .read_exact(&mut body)
        .map_err(io("reading the next action"))?;
    if code != "200" {
        return Err(BridgeError::Wire(format!(
            "/train answered {} ({})",
            status.trim(),
            String::from_utf8_lossy(&body)
                .chars()
                .take(200)
                .collect::<String>()
        )));
    }
    Ok((body, close))
}

/// Longest status or header line read (a real one is under 200 bytes).
pub const MAX_LINE: usize = 8 * 1024;
/// Most header lines one response may have.
pub const MAX_HEADERS: usize = 100;
/// Largest body read: an action is a JSON document of a few kB.
pub const MAX_BODY: usize = 64 << 20;

/// One line, at most [`MAX_LINE`] bytes (`envs::files::read_line_bounded`); a longer one is a
/// wire error, not an allocation.
fn read_line_bounded(reader: &mut impl BufRead, line: &mut String) -> Result<usize> {
    match envs::files::read_line_bounded(reader, MAX_LINE) {
        Ok(Some(bytes)) => {
            line.push_str(&String::from_utf8_lossy(&bytes));
            Ok(bytes.len())
        }
        Ok(None) => Ok(0),
        Err(e) if e.kind() == std::io::ErrorKind::InvalidData => Err(BridgeError::Wire(format!(
            "an HTTP line longer than {MAX_LINE} bytes"
        ))),
        Err(source) => Err(BridgeError::Io {
            what: "reading the next action".into(),
            source,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Read;

    #[test]
    fn the_body_follows_the_2_1_0_parser_rules() {
        let body = multipart("B", b"{}", "t", &[(Field::Rgb, vec![1, 2, 3])]);
        let text = String::from_utf8_lossy(&body);
        assert!(text.starts_with("\r\n--B\r\nContent-Type: text/plain; charset=utf-8\r\n"));
        assert!(text.contains("Content-disposition: form-data; name=\"metadata\"\r\n\r\n{}"));
        assert!(text.contains("name=\"token\"\r\n\r\nt\r\n--B"));
        assert!(
            text.contains("name=\"image\"; filename=\"image\"\r\n\r\n\u{1}\u{2}\u{3}\r\n--B--\r\n")
        );
        // No header line may hold a second colon (the parser splits on ':').
        for line in text.split("\r\n").filter(|l| l.starts_with("Content-")) {
            assert_eq!(line.matches(':').count(), 1, "{line}");
        }
    }

    /// A server that answers one POST with `reply`: the client's error, as text.
    fn answer_with(reply: Vec<u8>) -> String {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let server = std::thread::spawn(move || {
            let (mut s, _) = listener.accept().unwrap();
            let mut buf = [0u8; 4096];
            let _ = s.read(&mut buf);
            let _ = s.write_all(&reply);
        });
        let mut c = Client::connect("127.0.0.1", port).unwrap();
        let out = c.post("B", b"{}");
        server.join().unwrap();
        match out {
            Ok(body) => format!("ok {}", body.len()),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn responses_from_outside_are_read_within_bounds() {
        let ok = answer_with(b"HTTP/1.1 200 OK\r\nContent-Length: 2\r\n\r\n{}".to_vec());
        assert_eq!(ok, "ok 2");
        // A body claimed larger than any action: refused before allocating it.
        let err =
            answer_with(b"HTTP/1.1 200 OK\r\nContent-Length: 99999999999999\r\n\r\n".to_vec());
        assert!(
            err.contains("99999999999999") && err.contains("body"),
            "{err}"
        );
        let mut long = b"HTTP/1.1 200 OK\r\nX: ".to_vec();
        long.extend(std::iter::repeat_n(b'a', 3 * MAX_LINE));
        let err = answer_with(long);
        assert!(err.contains("longer than"), "{err}");
        let mut many = b"HTTP/1.1 200 OK\r\n".to_vec();
        for _ in 0..=MAX_HEADERS {
            many.extend(b"X: y\r\n");
        }
        let err = answer_with(many);
        assert!(err.contains("header lines"), "{err}");
    }
}
