//! Which environment an evaluation runs on: the built-in simulator, or AI2-THOR through the
//! pyo3 bridge (feature `thor`).

use std::sync::Arc;

use anyhow::Result;
use envs::alfred::{Constants, Layouts};
use envs::{Env, Simulator};

/// A backend every worker opens its own environment from.
#[derive(Clone, Debug)]
pub enum Backend {
    Builtin,
    #[cfg(feature = "thor")]
    Thor(python_bridge::thor::ThorConfig),
}

impl Backend {
    /// The name results files record (`builtin`, `thor`).
    pub fn name(&self) -> &'static str {
        match self {
            Backend::Builtin => "builtin",
            #[cfg(feature = "thor")]
            Backend::Thor(_) => "thor",
        }
    }

    /// A fresh environment (for thor: a started controller).
    pub fn open(
        &self,
        layouts: &Arc<Layouts>,
        constants: &Arc<Constants>,
    ) -> Result<Box<dyn Env + Send>> {
        Ok(match self {
            Backend::Builtin => {
                Box::new(Simulator::new(Arc::clone(layouts), Arc::clone(constants)))
            }
            #[cfg(feature = "thor")]
            Backend::Thor(config) => Box::new(python_bridge::thor::ThorEnv::start(config.clone())?),
        })
    }
}
