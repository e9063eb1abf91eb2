// With `thor`, the binary embeds Python: point it at the libpython it was linked against, not
// whichever the system loader finds first (pyo3's own rpath does not propagate).
fn main() {
    #[cfg(feature = "thor")]
    pyo3_build_config::add_libpython_rpath_link_args();
}
