//! ai2thor 5.x's FIFO framing: fields of `[type: u8][len: u32 big-endian][len bytes]`, a message
//! ends with a header of type 0xFF (its length is read and ignored).

use std::io::{ErrorKind, Read, Write};

use crate::error::{BridgeError, Result};

/// Field types of `ai2thor/fifo_server.py` (`FieldType`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Field {
    Metadata = 1,
    Action = 2,
    Rgb = 4,
    Depth = 5,
    Classes = 8,
    Ids = 9,
    EndOfMessage = 255,
}

/// The biggest field we accept from the client: actions are small JSON documents.
const MAX_FIELD: u32 = 64 << 20;

/// One message's fields: (type byte, body), in order.
/// Most fields one message may hold (AI2-THOR's carry a handful: metadata and frames).
pub const MAX_FIELDS: usize = 64;

pub type Fields = Vec<(u8, Vec<u8>)>;

/// Read one message. `None` when the client closed the pipe between messages (ai2thor's
/// `stop()`).
pub fn read_message(r: &mut impl Read) -> Result<Option<Fields>> {
    let mut fields = Vec::new();
    loop {
        if fields.len() >= MAX_FIELDS {
            return Err(BridgeError::Wire(format!(
                "a message of more than {MAX_FIELDS} fields"
            )));
        }
        let mut header = [0u8; 5];
        match read_full(r, &mut header)? {
            0 if fields.is_empty() => return Ok(None),
            5 => {}
            n => {
                return Err(BridgeError::Wire(format!(
                    "the pipe closed inside a field header ({n} of 5 bytes)"
                )))
            }
        }
        if header[0] == Field::EndOfMessage as u8 {
            return Ok(Some(fields));
        }
        let len = u32::from_be_bytes([header[1], header[2], header[3], header[4]]);
        if len > MAX_FIELD {
            return Err(BridgeError::Wire(format!(
                "field of type {} claims {len} bytes (more than {MAX_FIELD})",
                header[0]
            )));
        }
        let mut body = vec![0u8; len as usize];
        let got = read_full(r, &mut body)?;
        if got != body.len() {
            return Err(BridgeError::Wire(format!(
                "the pipe closed inside a field of type {} ({got} of {len} bytes)",
                header[0]
            )));
        }
        fields.push((header[0], body));
    }
}

/// Write one message and flush it.
pub fn write_message(w: &mut impl Write, fields: &[(Field, &[u8])]) -> Result<()> {
    let io = |source| BridgeError::Io {
        what: "writing to the server pipe".into(),
        source,
    };
    for (field, body) in fields {
        let len = u32::try_from(body.len())
            .map_err(|_| BridgeError::Wire(format!("{field:?} field of {} bytes", body.len())))?;
        w.write_all(&[*field as u8]).map_err(io)?;
        w.write_all(&len.to_be_bytes()).map_err(io)?;
        w.write_all(body).map_err(io)?;
    }
    w.write_all(&[Field::EndOfMessage as u8, 0, 0, 0, 0])
        .map_err(io)?;
    w.flush().map_err(io)
}

/// Like `read_exact`, but reports how much arrived before end of file.
fn read_full(r: &mut impl Read, buf: &mut [u8]) -> Result<usize> {
    let mut at = 0;
    while at < buf.len() {
        match r.read(&mut buf[at..]) {
            Ok(0) => break,
            Ok(n) => at += n,
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(source) => {
                return Err(BridgeError::Io {
                    what: "reading the client pipe".into(),
                    source,
                })
            }
        }
    }
    Ok(at)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_and_match_the_python_layout() {
        let mut out = Vec::new();
        write_message(&mut out, &[(Field::Action, b"{}")]).unwrap();
        // struct.pack("!BI", 2, 2) + b"{}" + struct.pack("!BI", 255, 0)
        assert_eq!(out, [2, 0, 0, 0, 2, b'{', b'}', 255, 0, 0, 0, 0]);
        let mut r = &out[..];
        let fields = read_message(&mut r).unwrap().unwrap();
        assert_eq!(fields, vec![(2u8, b"{}".to_vec())]);
        assert!(read_message(&mut r).unwrap().is_none());
    }

    #[test]
    fn truncated_and_oversized_fields_are_errors() {
        let mut r: &[u8] = &[2, 0, 0, 0, 9, b'{'];
        let e = read_message(&mut r).unwrap_err().to_string();
        assert!(e.contains("1 of 9 bytes"), "{e}");
        let mut r: &[u8] = &[2, 0xff, 0xff, 0xff, 0xff];
        let e = read_message(&mut r).unwrap_err().to_string();
        assert!(e.contains("claims"), "{e}");
        let mut r: &[u8] = &[2, 0];
        assert!(read_message(&mut r).is_err());
        // Endless empty fields: refused at the bound, not collected forever.
        let flood: Vec<u8> = std::iter::repeat_n([2u8, 0, 0, 0, 0], MAX_FIELDS + 1)
            .flatten()
            .collect();
        let e = read_message(&mut &flood[..]).unwrap_err().to_string();
        assert!(e.contains("more than 64 fields"), "{e}");
    }
}
