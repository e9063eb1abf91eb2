//! Where the files the project ships (`data/`: ALFRED's run-time files, the model, the semantic
//! table, the goal encoder) are found, so that a moved or installed binary still finds them.
//!
//! Each is looked up in this order (a command-line flag, where one exists, comes first and is
//! handled by the caller): its environment variable; `data/REL` or `share/scene-llm/data/REL`
//! in the executable's folder or one of the three above it (a moved checkout's
//! `target/release/scene-llm`, or an install's `bin/scene-llm`); the source tree the binary was
//! built from.

use std::path::{Path, PathBuf};

/// One file or folder of the bundle.
#[derive(Clone, Copy, Debug)]
pub struct Item {
    /// What it is, in words.
    pub what: &'static str,
    /// Its path under `data/`.
    pub rel: &'static str,
    /// The environment variable that overrides it.
    pub var: &'static str,
    /// The flag that overrides it, where one exists.
    pub flag: Option<&'static str>,
}

pub const ALFRED: Item = Item {
    what: "ALFRED run-time files (layouts, constants, valid_seen)",
    rel: "alfred",
    var: "SCENE_LLM_DATA",
    flag: Some("--data-dir"),
};
pub const MODEL: Item = Item {
    what: "Scene-LLM checkpoint",
    rel: "model",
    var: "SCENE_LLM_MODEL",
    flag: Some("--checkpoint"),
};
pub const SEMANTIC: Item = Item {
    what: "semantic table of the object classes",
    rel: "semantic/minilm_l6_classes.json",
    var: "SCENE_LLM_SEMANTIC",
    flag: None,
};
pub const ENCODER: Item = Item {
    what: "goal encoder (MiniLM)",
    rel: "encoder",
    var: "SCENE_LLM_ENCODER",
    flag: None,
};

/// Every item, in the order `scene-llm paths` lists them.
pub const ALL: [Item; 4] = [ALFRED, MODEL, SEMANTIC, ENCODER];

/// Which rule found an item.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Found {
    /// Its environment variable.
    Variable,
    /// A `data/` folder at or above the executable.
    BesideExecutable,
    /// The source tree the binary was built from.
    SourceTree,
    /// Nowhere: `path` is the source tree's, which does not exist.
    Missing,
}

/// Where an item is, and how it was found.
#[derive(Clone, Debug)]
pub struct Located {
    pub path: PathBuf,
    pub found: Found,
    /// Every place looked at, in order.
    pub searched: Vec<PathBuf>,
}

impl Item {
    /// Look the item up (see the module's order). An item found nowhere is `Missing`, with the
    /// source tree's path, so that the error of whoever opens it names a real place.
    pub fn locate(self) -> Located {
        let mut searched = Vec::new();
        if let Some(value) = std::env::var_os(self.var) {
            // A variable that is set wins, even when wrong: its error then names it.
            let path = PathBuf::from(value);
            return Located {
                searched: vec![path.clone()],
                path,
                found: Found::Variable,
            };
        }
        for candidate in beside_executable(self.rel) {
            if candidate.exists() {
                searched.push(candidate.clone());
                return Located {
                    path: candidate,
                    found: Found::BesideExecutable,
                    searched,
                };
            }
            searched.push(candidate);
        }
        let path = source_tree().join("data").join(self.rel);
        searched.push(path.clone());
        let found = if path.exists() {
            Found::SourceTree
        } else {
            Found::Missing
        };
        Located {
            path,
            found,
            searched,
        }
    }

    /// The item's path, or an error that says where it was looked for and how to point at it.
    pub fn require(self) -> crate::Result<PathBuf> {
        let located = self.locate();
        if located.found == Found::Variable && !located.path.exists() {
            return Err(crate::EnvError::NotBundled {
                what: self.what,
                searched: located.path.display().to_string(),
                hint: format!(
                    "${} names a path that does not exist: fix it, or unset it to use the \
                     bundled one",
                    self.var
                ),
            });
        }
        if located.found == Found::Missing {
            return Err(crate::EnvError::NotBundled {
                what: self.what,
                searched: located
                    .searched
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
                hint: match self.flag {
                    Some(flag) => format!("pass {flag} or set {}", self.var),
                    None => format!("set {}", self.var),
                },
            });
        }
        Ok(located.path)
    }
}

impl Found {
    pub fn describe(&self, item: &Item) -> String {
        match self {
            Found::Variable => format!("from ${}", item.var),
            Found::BesideExecutable => "beside the executable".into(),
            Found::SourceTree => "the source tree".into(),
            Found::Missing => "MISSING".into(),
        }
    }
}

/// The workspace the binary was built from (this crate's parent folder).
fn source_tree() -> PathBuf {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest.parent().unwrap_or(manifest).to_path_buf()
}

/// `data/REL` and `share/scene-llm/data/REL` in the executable's folder and the three above.
fn beside_executable(rel: &str) -> Vec<PathBuf> {
    let Ok(exe) = std::env::current_exe() else {
        return Vec::new();
    };
    let exe = exe.canonicalize().unwrap_or(exe);
    exe.ancestors()
        .skip(1)
        .take(4)
        .flat_map(|dir| {
            [
                dir.join("data").join(rel),
                dir.join("share/scene-llm/data").join(rel),
            ]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// From inside the checkout (tests run from target/), every item is found, and by the
    /// executable's folders before the source tree: the same `data/` here.
    #[test]
    fn a_checkout_finds_every_item_beside_its_executable() {
        for item in ALL {
            if std::env::var_os(item.var).is_some() {
                continue;
            }
            let located = item.locate();
            assert_eq!(located.found, Found::BesideExecutable, "{item:?}");
            assert_eq!(
                located.path.canonicalize().unwrap(),
                source_tree()
                    .join("data")
                    .join(item.rel)
                    .canonicalize()
                    .unwrap()
            );
            assert!(!located.path.to_string_lossy().contains(".."));
        }
    }
}
