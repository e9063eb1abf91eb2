//! The progress bar of long data preparation (look-arounds, replays, goal encodings).

use indicatif::{ProgressBar, ProgressStyle};

/// A bar of `len` units named `what`, on stderr.
pub fn bar(len: usize, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len as u64);
    let template = format!("{{elapsed_precise}} [{{bar:40}}] {{pos}}/{{len}} {what} {{msg}}");
    // The template is fixed but for `what`; a bad one only loses the bar's style.
    if let Ok(style) = ProgressStyle::with_template(&template) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}
