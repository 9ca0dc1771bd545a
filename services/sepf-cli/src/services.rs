//! Finding the service binaries. The supervisor looks next to `sepf` and on
//! `PATH` first; this fallback is consulted when a `sepf-*` service is found
//! nowhere (e.g. `cargo run --bin sepf` built only this binary).

use std::path::PathBuf;

/// The program (and leading arguments) that provides `bin`, if any.
pub fn fallback(bin: &str) -> Option<(PathBuf, Vec<String>)> {
    let _ = bin;
    None
}
