//! The training run's caches in its output folder: feature blocks as safetensors (`f0`, `f1`,
//! …), pairs as JSON lines, and the key of what they were made from, so that a cache made from
//! other data is rebuilt rather than trained on.

use std::io::{BufRead, Write};
use std::path::Path;

use candle_core::{Device, Tensor};

use super::PlanningPair;
use crate::error::{PlannerError, Result};
use crate::saw::SawFormat;
use crate::tokens::TokenRecipe;

/// Pairs and the feature blocks they point at.
pub type Pairs = (Vec<PlanningPair>, Vec<Vec<f32>>);

/// Feature blocks of `dim` columns, block i as tensor `f{i}`, written whole or not at all.
pub fn save_features(path: &Path, features: &[Vec<f32>], dim: usize) -> Result<()> {
    let map = features
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let rows = f.len() / dim;
            Ok((
                format!("f{i}"),
                Tensor::from_slice(f, (rows, dim), &Device::Cpu)?,
            ))
        })
        .collect::<Result<std::collections::HashMap<_, _>>>()?;
    envs::files::replace_with(path, |tmp| {
        candle_core::safetensors::save(&map, tmp).map_err(std::io::Error::other)
    })
    .map_err(PlannerError::write(path))
}

/// What [`save_features`] wrote; a block of another width, or a stray tensor, is an error
/// that names the file and the tensor.
pub fn load_features(path: &Path, dim: usize) -> Result<Vec<Vec<f32>>> {
    let map = candle_core::safetensors::load(path, &Device::Cpu)
        .map_err(|e| PlannerError::data(path, e))?;
    let mut out = vec![Vec::new(); map.len()];
    for (name, t) in map {
        let i: usize = name
            .strip_prefix('f')
            .and_then(|n| n.parse().ok())
            .filter(|&i| i < out.len())
            .ok_or_else(|| PlannerError::data(path, format!("unexpected tensor {name}")))?;
        let (_, d) = t.dims2()?;
        if d != dim {
            return Err(PlannerError::data(
                path,
                format!("{name} has {d} columns, expected {dim}"),
            ));
        }
        out[i] = t.flatten_all()?.to_vec1()?;
    }
    Ok(out)
}

/// One JSON line per pair (what [`read_pairs`] reads back), written whole or not at all.
pub fn write_pairs(path: &Path, pairs: &[PlanningPair]) -> Result<()> {
    envs::files::replace_with(path, |tmp| {
        let mut w = std::io::BufWriter::new(std::fs::File::create(tmp)?);
        for p in pairs {
            let line = serde_json::to_string(p).map_err(std::io::Error::other)?;
            writeln!(w, "{line}")?;
        }
        w.flush()
    })
    .map_err(PlannerError::write(path))
}

/// The pairs of a JSON-lines file; a bad line is an error naming the file and the line.
pub fn read_pairs(path: &Path) -> Result<Vec<PlanningPair>> {
    let file = std::fs::File::open(path).map_err(PlannerError::io(path))?;
    std::io::BufReader::new(file)
        .lines()
        .enumerate()
        .map(|(i, l)| {
            let l = l.map_err(PlannerError::io(path))?;
            serde_json::from_str(&l)
                .map_err(|e| PlannerError::data(path, format!("line {}: {e}", i + 1)))
        })
        .collect()
}

/// What a run's cached pairs and features are made from: the data (its canonical path and a
/// digest of its bytes, or of a folder's file names, sizes and times), `--limit`, `--sample`,
/// the 3D token recipe and the "I saw" format. A cache made from anything else is rebuilt.
pub fn cache_key(
    data: &Path,
    limit: Option<usize>,
    sample: Option<(usize, u64)>,
    tokens: TokenRecipe,
    saw: SawFormat,
) -> Result<serde_json::Value> {
    let canonical = std::fs::canonicalize(data).map_err(PlannerError::io(data))?;
    let digest = envs::files::digest(&canonical).map_err(PlannerError::io(&canonical))?;
    let mut key = serde_json::json!({
        "data": canonical.display().to_string(),
        "data_digest": digest,
        "limit": limit,
        "tokens": format!("{tokens:?}"),
        "saw": saw.name(),
    });
    // Only when drawn: the caches of runs from before --sample keep their keys.
    if let Some((n, seed)) = sample {
        key["sample"] = serde_json::json!({ "n": n, "seed": seed });
    }
    Ok(key)
}

/// Whether the cache beside `key_path` was made from `key`. A cache from before caches were
/// keyed (no key file) is trusted, with a warning, so long runs keep their caches.
pub fn cache_is_for(key_path: &Path, key: &serde_json::Value, pairs: &Path) -> Result<bool> {
    if !key_path.exists() {
        eprintln!(
            "warning: {} has no key ({}); reusing it as it is — delete it to rebuild",
            pairs.display(),
            key_path.display()
        );
        return Ok(true);
    }
    let text = std::fs::read_to_string(key_path).map_err(PlannerError::io(key_path))?;
    let old: serde_json::Value = serde_json::from_str(&text).unwrap_or(serde_json::Value::Null);
    if &old != key {
        eprintln!(
            "{} was made from other inputs ({}); building it again",
            pairs.display(),
            key_path.display()
        );
    }
    Ok(&old == key)
}

/// The key of a cache, beside it, written whole or not at all.
pub fn write_key(key_path: &Path, key: &serde_json::Value) -> Result<()> {
    let text = serde_json::to_string_pretty(key).map_err(|e| PlannerError::data(key_path, e))?;
    envs::files::write_atomic(key_path, text.as_bytes()).map_err(PlannerError::write(key_path))
}

/// Pairs and their feature blocks, read from a cache made from `key`, or `None` when there is
/// none or it was made from something else.
pub fn read_cached(
    pairs_path: &Path,
    features_path: &Path,
    key: &serde_json::Value,
    dim: usize,
) -> Result<Option<Pairs>> {
    let key_path = pairs_path.with_extension("key.json");
    if pairs_path.exists() && features_path.exists() && cache_is_for(&key_path, key, pairs_path)? {
        return Ok(Some((
            read_pairs(pairs_path)?,
            load_features(features_path, dim)?,
        )));
    }
    Ok(None)
}

/// Writes pairs, their feature blocks and the key they were made from.
pub fn write_cached(
    pairs_path: &Path,
    features_path: &Path,
    key: &serde_json::Value,
    pairs: &[PlanningPair],
    features: &[Vec<f32>],
    dim: usize,
) -> Result<()> {
    save_features(features_path, features, dim)?;
    write_pairs(pairs_path, pairs)?;
    write_key(&pairs_path.with_extension("key.json"), key)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn features_and_pairs_read_back_as_written() {
        let dir = tempfile::tempdir().unwrap();
        let (fp, pp) = (dir.path().join("f.safetensors"), dir.path().join("p.jsonl"));
        let blocks = vec![vec![1.0, 2.0, 3.0, 4.0], vec![5.0, 6.0], Vec::new()];
        let pairs = vec![super::super::frame_pair("t", 1, "a mug, ahead, near.")];
        let key = serde_json::json!({"data": "x"});
        write_cached(&pp, &fp, &key, &pairs, &blocks, 2).unwrap();
        let (p, f) = read_cached(&pp, &fp, &key, 2).unwrap().unwrap();
        assert_eq!(p, pairs);
        assert_eq!(f, blocks);
        // Made from other inputs: not read.
        assert!(read_cached(&pp, &fp, &serde_json::json!({"data": "y"}), 2)
            .unwrap()
            .is_none());
        // Another width is an error naming the file and the tensor.
        let e = load_features(&fp, 3).unwrap_err().to_string();
        assert!(
            e.contains("f.safetensors") && e.contains("columns, expected 3"),
            "{e}"
        );
    }

    #[test]
    fn a_bad_pairs_line_names_its_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pairs.jsonl");
        let good = serde_json::to_string(&super::super::frame_pair("t", 0, "x")).unwrap();
        std::fs::write(&path, format!("{good}\n{{\"task\": 3}}\n")).unwrap();
        let e = read_pairs(&path).unwrap_err().to_string();
        assert!(e.contains("pairs.jsonl") && e.contains("line 2"), "{e}");
    }
}
