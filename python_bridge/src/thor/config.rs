//! How to start AI2-THOR: the controller parameters, with ALFRED's defaults.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{BridgeError, Result};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ThorConfig {
    /// The Unity build (`local_executable_path`); `None` lets ai2thor find or download its own.
    pub executable: Option<PathBuf>,
    /// X display; ALFRED passes `"0"`. Any string will do for the built-in stand-in.
    pub x_display: String,
    /// ai2thor 5.x platform (`Linux64`, `CloudRendering`); `None` = the client's default.
    pub platform: Option<String>,
    pub width: usize,
    pub height: usize,
    /// ALFRED's `MediumCloseFitShadows`.
    pub quality: String,
    /// Folders put first on Python's `sys.path` (a virtual environment's site-packages:
    /// an embedded interpreter ignores `VIRTUAL_ENV`).
    pub python_path: Vec<PathBuf>,
    /// ai2thor's home (`~/.ai2thor`: logs, downloaded builds, which 5.x prunes); `None` = the
    /// user's.
    pub home: Option<PathBuf>,
    /// ai2thor 5.x's wait for one answer (its `server_timeout`, 100 s by default).
    pub server_timeout_s: f64,
}

impl Default for ThorConfig {
    fn default() -> ThorConfig {
        ThorConfig {
            executable: None,
            x_display: "0".into(),
            platform: None,
            width: 300,
            height: 300,
            quality: "MediumCloseFitShadows".into(),
            python_path: Vec::new(),
            home: None,
            server_timeout_s: 100.0,
        }
    }
}

impl ThorConfig {
    /// Read a JSON config; missing fields keep ALFRED's defaults.
    pub fn load(path: &Path) -> Result<ThorConfig> {
        let text = std::fs::read_to_string(path).map_err(|e| BridgeError::Config {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let mut config: ThorConfig =
            serde_json::from_str(&text).map_err(|e| BridgeError::Config {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
        config.check(path)?;
        Ok(config)
    }

    /// Check the values and make the executable path absolute (the client launches it from
    /// its own working directory rules: a bare relative name is looked up on `PATH`).
    pub fn check(&mut self, path: &Path) -> Result<()> {
        if self.width < 300 || self.height < 300 {
            return Err(BridgeError::Config {
                path: path.to_path_buf(),
                message: format!(
                    "width/height {}×{}: ai2thor 2.1.0 rejects frames smaller than 300×300",
                    self.width, self.height
                ),
            });
        }
        if let Some(exe) = &self.executable {
            if !exe.is_file() {
                return Err(BridgeError::Config {
                    path: path.to_path_buf(),
                    message: format!("executable {} does not exist", exe.display()),
                });
            }
            self.executable = Some(std::path::absolute(exe).map_err(|e| BridgeError::Config {
                path: path.to_path_buf(),
                message: format!("executable {}: {e}", exe.display()),
            })?);
        }
        Ok(())
    }

    /// A config for the built-in stand-in at `executable`.
    pub fn standin(executable: &Path) -> ThorConfig {
        ThorConfig {
            executable: Some(executable.to_path_buf()),
            ..ThorConfig::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `--thor-config` files from outside: mutations of a full config never panic.
    #[test]
    fn thor_configs_are_fuzzed() {
        let dir = tempfile::tempdir().unwrap();
        let seed = serde_json::to_vec_pretty(&serde_json::json!({
            "executable": null, "x_display": "0", "platform": null, "width": 300,
            "height": 300, "quality": "MediumCloseFitShadows", "python_path": ["/tmp"],
            "home": null, "server_timeout_s": 100.0
        }))
        .unwrap();
        let path = dir.path().join("thor.json");
        std::fs::write(&path, &seed).unwrap();
        ThorConfig::load(&path).unwrap();
        fuzzing::run("thor.json", &[seed], |bytes| {
            std::fs::write(&path, bytes).unwrap();
            let _ = ThorConfig::load(&path);
        });
    }
}
