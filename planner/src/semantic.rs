//! Per-class semantic vectors: one D-dimensional row per class name, from a text encoder, so a
//! point's semantic feature is a table row picked by its class index (never copied per point).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{PlannerError, Result};

/// The table as stored on disk (`data/semantic/*.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SemanticTable {
    /// Which encoder made the rows, and how (for the file's provenance).
    pub model: String,
    pub dim: usize,
    pub names: Vec<String>,
    /// `names.len() · dim` values, row-major.
    pub vectors: Vec<f32>,
}

/// The bundled table (`data/semantic/minilm_l6_classes.json`, see its README), overridable
/// with `SCENE_LLM_SEMANTIC` (see `envs::bundled` for where else it is looked for).
pub fn bundled_path() -> std::path::PathBuf {
    envs::bundled::SEMANTIC.locate().path
}

impl SemanticTable {
    pub fn new(model: &str, dim: usize, names: Vec<String>, vectors: Vec<f32>) -> Result<Self> {
        if dim == 0 || vectors.len() != names.len() * dim {
            return Err(PlannerError::Table {
                path: "<memory>".into(),
                message: format!(
                    "{} classes × {dim} dims needs {} values, got {}",
                    names.len(),
                    names.len() * dim,
                    vectors.len()
                ),
            });
        }
        Ok(SemanticTable {
            model: model.to_string(),
            dim,
            names,
            vectors,
        })
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| PlannerError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let table: SemanticTable =
            serde_json::from_str(&text).map_err(|e| PlannerError::Table {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
        SemanticTable::new(&table.model, table.dim, table.names, table.vectors).map_err(|e| {
            PlannerError::Table {
                path: path.to_path_buf(),
                message: e.to_string(),
            }
        })
    }

    pub fn index_of(&self, class: &str) -> Option<usize> {
        self.names.iter().position(|n| n == class)
    }

    pub fn row(&self, index: usize) -> &[f32] {
        &self.vectors[index * self.dim..(index + 1) * self.dim]
    }
}

/// `ButterKnife` → `butter knife`, `TVStand` → `tv stand`: the text a class name is encoded as.
pub fn class_phrase(class: &str) -> String {
    let chars: Vec<char> = class.chars().collect();
    let mut out = String::new();
    for (i, &c) in chars.iter().enumerate() {
        let next_lower = chars.get(i + 1).is_some_and(|n| n.is_lowercase());
        let prev_lower = i > 0 && chars[i - 1].is_lowercase();
        if i > 0 && c.is_uppercase() && (prev_lower || next_lower) {
            out.push(' ');
        }
        out.extend(c.to_lowercase());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn class_names_become_phrases() {
        assert_eq!(class_phrase("ButterKnife"), "butter knife");
        assert_eq!(class_phrase("TVStand"), "tv stand");
        assert_eq!(class_phrase("CD"), "cd");
        assert_eq!(class_phrase("AppleSliced"), "apple sliced");
        assert_eq!(class_phrase("Apple"), "apple");
    }

    #[test]
    fn the_bundled_table_covers_every_class_and_puts_similar_ones_near() {
        let t = SemanticTable::load(&bundled_path()).unwrap();
        assert_eq!(t.dim, 384);
        for name in envs::classes::names().chain(["Floor", "Wall", "Nothing"]) {
            let i = t.index_of(name).unwrap_or_else(|| panic!("{name} missing"));
            let norm: f32 = t.row(i).iter().map(|v| v * v).sum();
            assert!((norm - 1.0).abs() < 1e-4, "{name}: |v|² = {norm}");
        }
        let cos = |a: &str, b: &str| -> f32 {
            let (a, b) = (t.row(t.index_of(a).unwrap()), t.row(t.index_of(b).unwrap()));
            a.iter().zip(b).map(|(x, y)| x * y).sum()
        };
        assert!(cos("Apple", "AppleSliced") > cos("Apple", "Sofa"));
        assert!(cos("Knife", "ButterKnife") > cos("Knife", "Bed"));
        assert!(cos("Mug", "Cup") > cos("Mug", "Toilet"));
        assert!(cos("Sofa", "ArmChair") > cos("Sofa", "Egg"));
    }

    #[test]
    fn a_bad_table_file_names_itself() {
        let dir = std::env::temp_dir().join(format!("semantic-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.json");
        std::fs::write(
            &path,
            r#"{"model": "m", "dim": 2, "names": ["A"], "vectors": [1.0]}"#,
        )
        .unwrap();
        let err = SemanticTable::load(&path).unwrap_err().to_string();
        assert!(
            err.contains("bad.json") && err.contains("needs 2 values"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn tables_check_their_shape() {
        let t = SemanticTable::new(
            "test",
            2,
            vec!["A".into(), "B".into()],
            vec![1.0, 0.0, 0.0, 1.0],
        );
        let t = t.unwrap();
        assert_eq!(t.row(1), &[0.0, 1.0]);
        assert_eq!(t.index_of("B"), Some(1));
        assert!(SemanticTable::new("test", 2, vec!["A".into()], vec![1.0]).is_err());
    }
}
