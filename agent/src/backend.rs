//! Which environment an evaluation runs on: the built-in simulator, or AI2-THOR through the
//! pyo3 bridge (feature `thor`).

use std::sync::Arc;

use anyhow::Result;
use envs::alfred::{Constants, Layouts};
use envs::sim::Visibility;
use envs::{Env, Simulator};

/// A backend every worker opens its own environment from.
#[derive(Clone, Debug)]
pub enum Backend {
    /// The built-in simulator under a visibility rule.
    Builtin(Visibility),
    #[cfg(feature = "thor")]
    Thor(python_bridge::thor::ThorConfig),
}

impl Backend {
    /// The name results files record (`builtin-rays`, `builtin-rendered`, `builtin-geometric`,
    /// `thor`).
    pub fn name(&self) -> &'static str {
        match self {
            // Files from before the rule was recorded say `builtin` (the rendered rule and the
            // scene rules of then), so no rule takes that name and they are never mixed in.
            Backend::Builtin(Visibility::Rays) => "builtin-rays",
            Backend::Builtin(Visibility::Rendered) => "builtin-rendered",
            Backend::Builtin(Visibility::Geometric) => "builtin-geometric",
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
            Backend::Builtin(visibility) => Box::new(
                Simulator::new(Arc::clone(layouts), Arc::clone(constants))
                    .with_visibility(*visibility),
            ),
            #[cfg(feature = "thor")]
            Backend::Thor(config) => Box::new(python_bridge::thor::ThorEnv::start(config.clone())?),
        })
    }
}
