//! Files replaced whole: a kill or a full disk during a write leaves the old file (or none),
//! never a torn one. Every crate that writes results, caches or checkpoints goes through here.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The temporary file beside `path` that [`replace_with`] renames into place.
fn temporary(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".tmp{}", std::process::id()));
    path.with_file_name(name)
}

/// Sync a folder, so that a rename inside it is on disk.
pub fn sync_dir(dir: &Path) -> std::io::Result<()> {
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    File::open(dir)?.sync_all()
}

/// Write `bytes` to `path` whole or not at all: temporary file, fsync, rename, fsync folder.
/// On an error the old file is untouched and the temporary one removed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    replace_with(path, |tmp| File::create(tmp)?.write_all(bytes))
}

/// [`write_atomic`] for a writer that takes a path (safetensors): `write` fills the temporary
/// file, which is then synced and renamed over `path`.
pub fn replace_with<E: From<std::io::Error>>(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), E> {
    let tmp = temporary(path);
    let written = write(&tmp).and_then(|()| {
        File::open(&tmp)?.sync_all()?;
        Ok(std::fs::rename(&tmp, path)?)
    });
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
        return written;
    }
    Ok(sync_dir(path.parent().unwrap_or(Path::new(".")))?)
}

/// One line of at most `max` bytes (its `\n` kept): `Ok(None)` at the end, `Err` of kind
/// `InvalidData` for a longer one — read from outside, a line must not decide how much memory
/// is taken.
pub fn read_line_bounded(
    reader: &mut impl std::io::BufRead,
    max: usize,
) -> std::io::Result<Option<Vec<u8>>> {
    use std::io::{BufRead, Read};
    let mut bytes = Vec::new();
    let n = reader.take(max as u64 + 1).read_until(b'\n', &mut bytes)?;
    if n == 0 {
        return Ok(None);
    }
    if bytes.len() > max {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("a line longer than {max} bytes"),
        ));
    }
    Ok(Some(bytes))
}

/// FNV-1a over bytes: a change detector, not a security boundary.
pub struct Fnv(u64);

impl Default for Fnv {
    fn default() -> Fnv {
        Fnv::new()
    }
}

impl Fnv {
    pub fn new() -> Fnv {
        Fnv(0xcbf2_9ce4_8422_2325)
    }

    pub fn eat(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    }

    fn eat_file(&mut self, path: &Path) -> std::io::Result<()> {
        let mut f = std::fs::File::open(path)?;
        let mut buf = vec![0u8; 1 << 20];
        loop {
            let n = std::io::Read::read(&mut f, &mut buf)?;
            if n == 0 {
                return Ok(());
            }
            self.eat(&buf[..n]);
        }
    }

    pub fn value(&self) -> u64 {
        self.0
    }

    fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }
}

/// A change detector for an input file or folder (16 hex digits): a file's bytes, or a
/// folder's file names (relative to it), sizes and modification times (a json_2.1.0 tree
/// holds thousands of files; reading them all would take longer than most runs it
/// identifies). Folders reached twice through links are read once.
pub fn digest(path: &Path) -> std::io::Result<String> {
    let mut h = Fnv::new();
    if path.is_dir() {
        let mut files = Vec::new();
        let mut stack = vec![path.to_path_buf()];
        let mut seen = std::collections::HashSet::new();
        while let Some(dir) = stack.pop() {
            if !seen.insert(std::fs::canonicalize(&dir)?) {
                continue;
            }
            for entry in std::fs::read_dir(&dir)? {
                let p = entry?.path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    let m = std::fs::metadata(&p)?;
                    let time = m
                        .modified()
                        .ok()
                        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                        .map_or(0, |d| d.as_nanos());
                    let name = p.strip_prefix(path).unwrap_or(&p).display().to_string();
                    files.push(format!("{name}\t{}\t{time}", m.len()));
                }
            }
        }
        files.sort();
        for f in &files {
            h.eat(f.as_bytes());
            h.eat(b"\n");
        }
    } else {
        h.eat_file(path)?;
    }
    Ok(h.hex())
}

/// The digest of the bytes of `files` (in the order given) and their names: what a set of
/// files holds, wherever it lies.
pub fn digest_files(files: &[PathBuf]) -> std::io::Result<String> {
    let mut h = Fnv::new();
    for f in files {
        let name = f.file_name().map(|n| n.to_string_lossy().into_owned());
        h.eat(name.unwrap_or_default().as_bytes());
        h.eat(b"\0");
        h.eat_file(f)?;
    }
    Ok(h.hex())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_atomic_write_replaces_whole_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.json");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two, longer").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "two, longer");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        // A folder in the way: an error, and nothing left behind.
        let sub = dir.path().join("sub");
        std::fs::create_dir(&sub).unwrap();
        assert!(write_atomic(&sub, b"x").is_err());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
    }
}
