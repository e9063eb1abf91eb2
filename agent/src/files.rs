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

/// [`envs::files::write_atomic`], with the file named in its error.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    envs::files::write_atomic(path, bytes).with_context(|| format!("writing {}", path.display()))
}

/// [`envs::files::replace_with`], with the file named in its error.
pub fn replace_with(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    envs::files::replace_with(path, write).with_context(|| format!("writing {}", path.display()))
}

/// Check before any work that `path` can be written as a file by `flag`'s owner: not a
/// folder, in a folder (created if missing), and writable. A run that would fail at its end to
/// write its summary fails at its start instead.
pub fn check_output_file(path: &Path, flag: &str) -> Result<()> {
    if path.is_dir() {
        bail!("{flag} {}: is a folder; give a file name", path.display());
    }
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty());
    if let Some(dir) = parent {
        if dir.exists() && !dir.is_dir() {
            bail!(
                "{flag} {}: {} is a file, not a folder",
                path.display(),
                dir.display()
            );
        }
        std::fs::create_dir_all(dir).with_context(|| {
            format!(
                "{flag} {}: cannot create the folder {}",
                path.display(),
                dir.display()
            )
        })?;
    }
    let existed = path.exists();
    std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(path)
        .with_context(|| format!("{flag} {}: cannot be written", path.display()))?;
    if !existed {
        let _ = std::fs::remove_file(path);
    }
    Ok(())
}

/// Check before any work that `path` can hold files (`--logs`, `--out` folders): a folder, or
/// nothing yet (it is created).
pub fn check_output_dir(path: &Path, flag: &str) -> Result<()> {
    if path.exists() && !path.is_dir() {
        bail!("{flag} {}: is a file; give a folder", path.display());
    }
    Ok(())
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
    fn a_failed_write_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let err = format!("{:#}", write_atomic(dir.path(), b"x").unwrap_err());
        assert!(err.contains(&dir.path().display().to_string()), "{err}");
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
