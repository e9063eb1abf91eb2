//! `scene-llm paths`: which bundled files this binary uses, and how it found them.

use std::path::Path;

use envs::bundled::{self, Found};

pub fn paths(data_dir: Option<&Path>) {
    let exe = std::env::current_exe()
        .map(|p| p.display().to_string())
        .unwrap_or_else(|e| format!("(unknown: {e})"));
    println!("scene-llm {} at {exe}", env!("CARGO_PKG_VERSION"));
    for item in bundled::ALL {
        let located = item.locate();
        let (path, how) = match (item.rel, data_dir) {
            ("alfred", Some(dir)) => (dir.to_path_buf(), "from --data-dir".to_string()),
            _ => (located.path.clone(), located.found.describe(&item)),
        };
        let missing = if located.found != Found::Missing && !path.exists() {
            " (MISSING)"
        } else {
            ""
        };
        let overrides = match item.flag {
            Some(flag) => format!("{flag} or ${}", item.var),
            None => format!("${}", item.var),
        };
        println!(
            "{}\n    {}  [{how}{missing}; override with {overrides}]",
            item.what,
            path.display()
        );
    }
    println!(
        "looked up in this order: the flag, the variable, data/ or share/scene-llm/data/ in the \
         executable's folder or the three above it, then the source tree it was built from"
    );
}
