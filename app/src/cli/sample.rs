//! `fvv sample`: writes the built-in synthetic capture.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::console::{sample_params, write_sample};

/// `fvv sample`.
#[derive(Debug, Args)]
pub struct SampleArgs {
    /// Output folder.
    pub dir: PathBuf,
    /// Number of frames.
    #[arg(long, default_value_t = 60)]
    pub frames: usize,
    /// Camera image width and height in pixels.
    #[arg(long, default_value_t = 512)]
    pub image_size: u32,
    /// Size of the ground-truth label maps.
    #[arg(long, default_value_t = 1024)]
    pub uv_size: u32,
    /// Write an imperfectly tracked proxy whose vertices slide over the true surface.
    #[arg(long)]
    pub proxy: bool,
    /// Scale of the proxy's slide (1 = the sample's own; 2 slides twice as
    /// far); refused where it could fold the proxy over the frames asked for.
    #[arg(
        long,
        default_value_t = 1.0,
        requires = "proxy",
        allow_negative_numbers = true
    )]
    pub drift: f32,
    /// Degrees the whole figure turns about its vertical axis over the
    /// sequence, under the fixed cameras and light (0 = none).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub turn: f32,
}

pub(super) fn run(a: &SampleArgs) -> Result<()> {
    let params = fvv_samples::SampleParams {
        drift: a.drift,
        turn_degrees: a.turn,
        ..sample_params(a.frames, a.image_size, a.uv_size, a.proxy)
    };
    write_sample(&a.dir, &params)?;
    println!("wrote {} ({} frames)", a.dir.display(), a.frames);
    Ok(())
}
