//! Which language model Scene-LLM extends: `tiny` (a small decoder trained from scratch on a
//! word-level vocabulary), a GGUF file (SmolLM2-135M as shipped), or a Hugging Face Llama folder.
//!
//! A checkpoint built on a pretrained base does not copy it: it names it by path and by the
//! SHA-256 of each of its files, and refuses to load on other bytes (a model whose weights moved
//! under its projector and adapter would plan nonsense without saying so).

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tokenizers::Tokenizer;

use crate::error::{PlannerError, Result};
use crate::model::{gguf::GgufFile, hf, LlamaConfig};

/// What `--backbone` names: `tiny`, `gguf:PATH` or `hf:DIR`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum BackboneSpec {
    Tiny,
    Gguf(PathBuf),
    Hf(PathBuf),
}

impl FromStr for BackboneSpec {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        match s.split_once(':') {
            _ if s == "tiny" => Ok(BackboneSpec::Tiny),
            Some(("gguf", p)) if !p.is_empty() => Ok(BackboneSpec::Gguf(p.into())),
            Some(("hf", p)) if !p.is_empty() => Ok(BackboneSpec::Hf(p.into())),
            _ => Err(format!(
                "{s:?} is not a backbone: use tiny, gguf:PATH (a .gguf file) or hf:DIR (a \
                 Hugging Face Llama folder)"
            )),
        }
    }
}

impl BackboneSpec {
    /// The backbone with its files' digests, read now.
    pub fn resolve(&self) -> Result<Backbone> {
        let (kind, path) = match self {
            BackboneSpec::Tiny => return Ok(Backbone::Tiny),
            BackboneSpec::Gguf(p) => (Kind::Gguf, p),
            BackboneSpec::Hf(p) => (Kind::Hf, p),
        };
        let path = std::fs::canonicalize(path).map_err(|source| PlannerError::Io {
            path: path.clone(),
            source,
        })?;
        let files = digests(&kind.files(&path)?)?;
        Ok(match kind {
            Kind::Gguf => Backbone::Gguf { path, files },
            Kind::Hf => Backbone::Hf { path, files },
        })
    }
}

/// The backbone a checkpoint records in `state.json`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Backbone {
    /// Trained from scratch with the checkpoint; its weights are the checkpoint's.
    #[default]
    Tiny,
    /// A GGUF file; `files` maps its file name to its SHA-256.
    Gguf {
        path: PathBuf,
        files: BTreeMap<String, String>,
    },
    /// A Hugging Face folder; `files` maps config, weight and tokenizer files to SHA-256s.
    Hf {
        path: PathBuf,
        files: BTreeMap<String, String>,
    },
}

#[derive(Clone, Copy)]
enum Kind {
    Gguf,
    Hf,
}

impl Kind {
    fn files(self, path: &Path) -> Result<Vec<PathBuf>> {
        match self {
            Kind::Gguf => Ok(vec![path.to_path_buf()]),
            Kind::Hf => hf::files(path),
        }
    }
}

/// A pretrained base, read: config, weights (Hugging Face names), tokenizer, end token.
pub struct Base {
    pub config: LlamaConfig,
    pub tensors: HashMap<String, Tensor>,
    pub tokenizer: Tokenizer,
    pub eos: u32,
}

impl Backbone {
    pub fn is_pretrained(&self) -> bool {
        !matches!(self, Backbone::Tiny)
    }

    /// `tiny`, `gguf:PATH` or `hf:DIR`, as `--backbone` takes it.
    pub fn name(&self) -> String {
        match self {
            Backbone::Tiny => "tiny".into(),
            Backbone::Gguf { path, .. } => format!("gguf:{}", path.display()),
            Backbone::Hf { path, .. } => format!("hf:{}", path.display()),
        }
    }

    /// Whether `spec` names this backbone (the same path; digests are checked on load).
    pub fn is(&self, spec: &BackboneSpec) -> bool {
        let same = |a: &Path, b: &Path| std::fs::canonicalize(b).is_ok_and(|b| b == a);
        match (self, spec) {
            (Backbone::Tiny, BackboneSpec::Tiny) => true,
            (Backbone::Gguf { path, .. }, BackboneSpec::Gguf(p)) => same(path, p),
            (Backbone::Hf { path, .. }, BackboneSpec::Hf(p)) => same(path, p),
            _ => false,
        }
    }

    /// The backbone with a relative path taken from `dir`, the checkpoint's folder: a bundled
    /// checkpoint names its base beside it (`base/…`), fetched there, not committed. The path
    /// is made absolute, so that a run trained from the bundle (`train --init data/smollm2`)
    /// records where the base is, not where it was from the working folder.
    pub fn anchored(self, dir: &Path) -> Backbone {
        let from_dir = |path: PathBuf| {
            let joined = dir.join(path);
            std::path::absolute(&joined).unwrap_or(joined)
        };
        match self {
            Backbone::Gguf { path, files } if path.is_relative() => Backbone::Gguf {
                path: from_dir(path),
                files,
            },
            Backbone::Hf { path, files } if path.is_relative() => Backbone::Hf {
                path: from_dir(path),
                files,
            },
            other => other,
        }
    }

    /// Check that the base's files still have the recorded digests; `checkpoint` is the
    /// `state.json` that recorded them, for the error.
    pub fn verify(&self, checkpoint: &Path) -> Result<()> {
        let (kind, path, files) = match self {
            Backbone::Tiny => return Ok(()),
            Backbone::Gguf { path, files } => (Kind::Gguf, path, files),
            Backbone::Hf { path, files } => (Kind::Hf, path, files),
        };
        if !path.exists() {
            return Err(PlannerError::Table {
                path: checkpoint.to_path_buf(),
                message: format!(
                    "extends the pretrained base {}, which is absent (a bundled checkpoint \
                     fetches SmolLM2's with scripts/fetch_base.sh {})",
                    path.display(),
                    checkpoint.parent().unwrap_or(checkpoint).display()
                ),
            });
        }
        let now = digests(&kind.files(path)?)?;
        for (name, want) in files {
            match now.get(name) {
                Some(got) if got == want => {}
                Some(got) => {
                    return Err(PlannerError::Table {
                        path: checkpoint.to_path_buf(),
                        message: format!(
                            "was trained on {} with SHA-256 {want}, but that file now has \
                             {got}: other base weights (restore the original, or train again)",
                            path.join(name).display()
                        ),
                    })
                }
                None => {
                    return Err(PlannerError::Table {
                        path: checkpoint.to_path_buf(),
                        message: format!(
                            "was trained on {} (SHA-256 {want}), which {} no longer holds",
                            name,
                            path.display()
                        ),
                    })
                }
            }
        }
        if let Some(extra) = now.keys().find(|n| !files.contains_key(*n)) {
            return Err(PlannerError::Table {
                path: checkpoint.to_path_buf(),
                message: format!(
                    "{} now holds {extra}, which the base it was trained on did not",
                    path.display()
                ),
            });
        }
        Ok(())
    }

    /// Read a pretrained base (after [`Backbone::verify`]); `None` for `tiny`.
    pub fn load(&self, device: &Device) -> Result<Option<Base>> {
        Ok(match self {
            Backbone::Tiny => None,
            Backbone::Gguf { path, .. } => {
                let mut file = GgufFile::open(path)?;
                let config = file.config()?;
                let (tokenizer, eos) = file.tokenizer()?;
                let tensors = file.tensors(device)?;
                Some(Base {
                    config,
                    tensors,
                    tokenizer,
                    eos,
                })
            }
            Backbone::Hf { path, .. } => {
                let p = hf::parts(path, device)?;
                Some(Base {
                    config: p.config,
                    tensors: p.tensors,
                    tokenizer: p.tokenizer,
                    eos: p.eos,
                })
            }
        })
    }
}

/// File name → SHA-256 (lower-case hex) of each file.
fn digests(files: &[PathBuf]) -> Result<BTreeMap<String, String>> {
    let mut out = BTreeMap::new();
    for f in files {
        let io = |source| PlannerError::Io {
            path: f.clone(),
            source,
        };
        let mut file = std::fs::File::open(f).map_err(io)?;
        let mut hasher = Sha256::new();
        let mut buf = vec![0u8; 1 << 20];
        loop {
            let n = file.read(&mut buf).map_err(io)?;
            if n == 0 {
                break;
            }
            hasher.update(&buf[..n]);
        }
        let name = f
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let hex: String = hasher
            .finalize()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        out.insert(name, hex);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backbones_parse_from_their_flag() {
        assert_eq!("tiny".parse(), Ok(BackboneSpec::Tiny));
        assert_eq!(
            "gguf:/m/smol.gguf".parse(),
            Ok(BackboneSpec::Gguf("/m/smol.gguf".into()))
        );
        assert_eq!("hf:llama".parse(), Ok(BackboneSpec::Hf("llama".into())));
        for bad in ["", "gguf:", "llama", "hf", "onnx:x"] {
            let e = bad.parse::<BackboneSpec>().unwrap_err();
            assert!(e.contains("tiny, gguf:PATH"), "{bad}: {e}");
        }
    }

    /// A bundle's relative base is taken from the bundle's folder and made absolute (the
    /// working folder's path before it); an absolute one is kept as it is.
    #[test]
    fn a_relative_base_is_anchored_at_the_checkpoint_as_an_absolute_path() {
        let files = BTreeMap::new();
        let gguf = |p: &str| Backbone::Gguf {
            path: p.into(),
            files: files.clone(),
        };
        let cwd = std::env::current_dir().unwrap();
        let Backbone::Gguf { path, .. } = gguf("base/s.gguf").anchored(Path::new("data/smollm2"))
        else {
            panic!("not gguf")
        };
        assert_eq!(path, cwd.join("data/smollm2/base/s.gguf"));
        let Backbone::Gguf { path, .. } = gguf("/m/s.gguf").anchored(Path::new("data/smollm2"))
        else {
            panic!("not gguf")
        };
        assert_eq!(path, PathBuf::from("/m/s.gguf"));
    }

    /// The digest is SHA-256 itself: FIPS 180-2's "abc" vector and the empty file.
    #[test]
    fn digests_are_sha256() {
        let dir = tempfile::tempdir().unwrap();
        let (abc, empty) = (dir.path().join("abc"), dir.path().join("empty"));
        std::fs::write(&abc, "abc").unwrap();
        std::fs::write(&empty, "").unwrap();
        let d = digests(&[abc, empty]).unwrap();
        assert_eq!(
            d["abc"],
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(
            d["empty"],
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
    }

    #[test]
    fn changed_base_weights_are_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("m.gguf");
        std::fs::write(&file, "weights").unwrap();
        let b = BackboneSpec::Gguf(file.clone()).resolve().unwrap();
        assert!(b.is(&BackboneSpec::Gguf(file.clone())) && !b.is(&BackboneSpec::Tiny));
        let state = Path::new("ckpt/state.json");
        b.verify(state).unwrap();
        std::fs::write(&file, "weightz").unwrap();
        let e = b.verify(state).unwrap_err().to_string();
        assert!(
            e.contains("ckpt/state.json") && e.contains("m.gguf") && e.contains("other base"),
            "{e}"
        );
        let json = serde_json::to_string(&b).unwrap();
        assert!(json.contains("\"kind\":\"gguf\""), "{json}");
        assert_eq!(serde_json::from_str::<Backbone>(&json).unwrap(), b);
    }
}
