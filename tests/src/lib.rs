//! End-to-end tests of the pipeline live in `tests/tests/`, benchmarks in
//! `tests/benches/`; this library holds the helpers they share: the
//! built-in sample, seeded synthetic inputs ([`inputs`], drawn from
//! `fvv_core::rng`) and the simple reference solvers the benches time as baselines
//! ([`reference`]). It depends on everything and nothing depends on it.

pub mod fuzz;
pub mod inputs;
pub mod reference;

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
