//! An ai2thor that cannot be imported is a clear "unavailable" error, not a panic. Its own test
//! binary: Python caches imports per process.
#![cfg(feature = "thor")]
#![allow(clippy::unwrap_used)]

use python_bridge::thor::{ThorConfig, ThorEnv};
use python_bridge::BridgeError;

#[test]
fn an_incomplete_ai2thor_package_is_reported_as_unavailable() {
    // A package named ai2thor without its controller module, first on sys.path.
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("ai2thor")).unwrap();
    std::fs::write(
        dir.path().join("ai2thor/__init__.py"),
        "__version__ = '5.0.0'\n",
    )
    .unwrap();
    let config = ThorConfig {
        python_path: vec![dir.path().to_path_buf()],
        ..ThorConfig::default()
    };
    match ThorEnv::start(config) {
        Err(BridgeError::Unavailable(message)) => {
            assert!(message.contains("ai2thor.controller"), "{message}");
            assert!(message.contains("pip install ai2thor"), "{message}");
        }
        Err(e) => panic!("expected Unavailable, got {e}"),
        Ok(_) => panic!("a package without a controller started"),
    }
}
