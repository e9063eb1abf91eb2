//! Ctrl-C during a long run. The first stops it at the next safe point (an eval between
//! episodes, a train after its step, with a checkpoint saved) and says how to resume; a second
//! ends the program at once (exit 130), which loses nothing either: results are appended one
//! finished episode at a time and checkpoints are replaced whole.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

static REQUESTED: OnceLock<Arc<AtomicBool>> = OnceLock::new();

/// Catch SIGINT from now on (commands that stop at safe points call this first).
pub fn install() -> std::io::Result<()> {
    let flag = REQUESTED.get_or_init(|| Arc::new(AtomicBool::new(false)));
    // Registered first, so it sees the flag before the second handler sets it: the first
    // Ctrl-C only sets it, a second one exits.
    signal_hook::flag::register_conditional_shutdown(
        signal_hook::consts::SIGINT,
        130,
        flag.clone(),
    )?;
    signal_hook::flag::register(signal_hook::consts::SIGINT, flag.clone())?;
    Ok(())
}

/// Whether Ctrl-C was pressed since [`install`].
pub fn requested() -> bool {
    REQUESTED.get().is_some_and(|f| f.load(Ordering::Relaxed))
}

/// A run stopped by Ctrl-C at a safe point; the binary exits 130 with this message.
#[derive(Debug)]
pub struct Interrupted {
    /// What was kept, in words.
    pub kept: String,
    /// The command that goes on.
    pub resume: String,
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "interrupted; {}. Resume with:\n  {}",
            self.kept, self.resume
        )
    }
}

impl std::error::Error for Interrupted {}

/// This program's command line, quoted for a POSIX shell, with `extra` appended unless it is
/// already there.
pub fn command_line(extra: Option<&str>) -> String {
    let mut args: Vec<String> = std::env::args().collect();
    if let Some(extra) = extra {
        if !args.iter().any(|a| a == extra) {
            args.push(extra.to_string());
        }
    }
    args.iter()
        .map(|a| {
            let plain = !a.is_empty()
                && a.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_./=:,%+@".contains(c));
            if plain {
                a.clone()
            } else {
                format!("'{}'", a.replace('\'', r"'\''"))
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}
