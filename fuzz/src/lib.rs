//! The properties the fuzz targets check, as plain functions that panic on
//! a violation: the targets call them, and so does the corpus replay test
//! (`tests/fuzz_corpus.rs`, run in the normal test suite on stable).

pub mod checks;
