//! End-to-end tests of the pipeline live in `tests/tests/`; this library
//! holds the helpers they share. It depends on everything and nothing
//! depends on it.

use std::path::Path;

use fvv_samples::{SampleParams, write_sample};

/// Writes a small built-in sample (fast enough for every test run).
///
/// # Panics
/// If the sample cannot be written: the tests cannot go on without it.
pub fn small_sample(dir: &Path, frames: usize, proxy: bool) {
    let params = SampleParams {
        frames,
        image_size: 256,
        uv_size: 256,
        proxy,
        ..Default::default()
    };
    write_sample(dir, &params, &|_, _| {}).expect("sample is written");
}
