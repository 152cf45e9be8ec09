//! Terminal progress for long core calls: a progress bar on stderr tied to
//! a core [`Progress`] handle, so stdout stays machine-readable.

use std::path::Path;

use anyhow::{Context, Result};
use fvv_core::progress::Progress;
use indicatif::{ProgressBar, ProgressStyle};

/// A progress bar on stderr labelled `what`, and the handle that drives it.
#[must_use]
pub fn bar(what: &str) -> (ProgressBar, Progress) {
    let pb = ProgressBar::new(0);
    if let Ok(style) =
        ProgressStyle::with_template("{msg:>10} [{bar:40}] {pos}/{len} {elapsed_precise} eta {eta}")
    {
        pb.set_style(style.progress_chars("=> "));
    }
    pb.set_message(what.to_string());
    let p = pb.clone();
    let progress = Progress::with_listener(move |done, total| {
        p.set_length(total as u64);
        p.set_position(done as u64);
    });
    (pb, progress)
}

/// Writes the built-in sample with a progress bar.
pub fn write_sample(dir: &Path, params: &fvv_samples::SampleParams) -> Result<()> {
    let (pb, _) = bar("sample");
    pb.set_length(params.frames as u64);
    fvv_samples::write_sample(dir, params, &|done, _| pb.set_position(done as u64))
        .with_context(|| format!("writing the sample to {}", dir.display()))?;
    pb.finish_and_clear();
    Ok(())
}

/// The built-in sample's parameters for the common options.
#[must_use]
pub fn sample_params(
    frames: usize,
    image_size: u32,
    uv_size: u32,
    proxy: bool,
) -> fvv_samples::SampleParams {
    fvv_samples::SampleParams {
        frames,
        image_size,
        uv_size,
        proxy,
        ..Default::default()
    }
}
