//! ALFRED evaluation runs: episodes in parallel workers, each finished episode appended to a
//! results file at once (a killed run resumes where it stopped), shards that merge, and the
//! summary of SR, GC, PLW-SR, PLW-GC and dynamic HLP, overall and per task type.
//!
//! - `results_file`: the versioned header; reading, resuming and repairing a results file.
//! - `selection`: which episodes a run covers (first N, stratified sample, shard).
//! - `summary`: SR, GC, PLW and HLP over a run's results, overall and per task type.
//! - `runner`: the parallel run, its logs folder, Ctrl-C and a full disk.
//! - `merge`: merging one run's shard files, and what they leave out or hold twice.

mod merge;
mod results_file;
mod runner;
mod selection;
mod summary;

pub use merge::{merge, Merged};
pub use results_file::{read_results, Header, Results, FORMAT, FORMAT_1, FORMAT_2, MAX_LINE_BYTES};
pub use runner::{evaluate, EvalRun, LOGS_RUN};
pub use selection::{selected_episodes, Selection};
pub use summary::Summary;
