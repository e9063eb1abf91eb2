// With `thor`, binaries that embed Python must find the libpython they were linked against,
// not the system's (docs: pyo3 does not propagate its rpath).
fn main() {
    #[cfg(feature = "thor")]
    pyo3_build_config::add_libpython_rpath_link_args();
}
