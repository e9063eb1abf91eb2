//! Crash-safe files: whole-file writes that are either complete or absent, and one writer per
//! results file.
//!
//! A kill (or a full disk) during a write must never lose what a file held before, so every
//! rewrite goes to a temporary file beside it, is synced, renamed over the old one, and the
//! folder is synced so the rename itself survives a power cut.

use std::fs::File;
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

/// The temporary file beside `path` that [`write_atomic`] renames into place.
fn temporary(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".tmp{}", std::process::id()));
    path.with_file_name(name)
}

/// Sync a folder, so that a rename inside it is on disk.
pub fn sync_dir(dir: &Path) -> Result<()> {
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    File::open(dir)
        .and_then(|d| d.sync_all())
        .with_context(|| format!("syncing the folder {}", dir.display()))
}

/// Write `bytes` to `path` whole or not at all: temporary file, fsync, rename, fsync folder.
/// On an error (a full disk) the old file is untouched and the temporary one removed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    replace_with(path, |tmp| {
        let mut f = File::create(tmp)?;
        f.write_all(bytes)?;
        Ok(())
    })
}

/// [`write_atomic`] for a writer that takes a path (safetensors): `write` fills the temporary
/// file, which is then synced and renamed over `path`.
pub fn replace_with(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let tmp = temporary(path);
    let written = write(&tmp).and_then(|()| {
        File::open(&tmp)?.sync_all()?;
        Ok(std::fs::rename(&tmp, path)?)
    });
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e).with_context(|| format!("writing {}", path.display()));
    }
    sync_dir(path.parent().unwrap_or(Path::new(".")))
}

/// The lock file of a results file: `results.jsonl` → `results.jsonl.lock`.
pub fn lock_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".lock");
    path.with_file_name(name)
}

/// An advisory lock held for a whole run; released when dropped (or when the process dies).
#[derive(Debug)]
pub struct WriterLock {
    _file: File,
}

/// Take the one-writer lock of `path` (a results file): a second writer gets an error that
/// names the file and the process holding it. The lock lives in `path.lock`, which holds the
/// holder's process id; the file itself is left alone.
pub fn lock_for_writing(path: &Path) -> Result<WriterLock> {
    let at = lock_path(path);
    if let Some(dir) = at.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&at)
        .with_context(|| format!("opening the lock {}", at.display()))?;
    match file.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let mut holder = String::new();
            let _ = file.read_to_string(&mut holder);
            let holder = holder.trim();
            bail!(
                "{} is being written by {} (lock {}); wait for it to finish, or choose another \
                 file",
                path.display(),
                if holder.is_empty() {
                    "another process".to_string()
                } else {
                    format!("process {holder}")
                },
                at.display()
            );
        }
        Err(std::fs::TryLockError::Error(e)) => {
            return Err(e).with_context(|| format!("locking {}", at.display()));
        }
    }
    file.set_len(0)?;
    file.rewind()?;
    write!(file, "{}", std::process::id())?;
    file.sync_all()?;
    Ok(WriterLock { _file: file })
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
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "{names:?}");
        // A folder in the way: an error naming the file, and nothing left behind.
        let sub = dir.path().join("sub");
        std::fs::create_dir(&sub).unwrap();
        let err = format!("{:#}", write_atomic(&sub, b"x").unwrap_err());
        assert!(err.contains("sub"), "{err}");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
    }

    #[test]
    fn a_second_writer_is_refused_with_the_holders_process_id() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.jsonl");
        let held = lock_for_writing(&p).unwrap();
        let err = format!("{:#}", lock_for_writing(&p).unwrap_err());
        assert!(
            err.contains(&format!("process {}", std::process::id())) && err.contains("r.jsonl"),
            "{err}"
        );
        drop(held);
        lock_for_writing(&p).unwrap();
    }
}
