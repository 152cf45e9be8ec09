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
}

pub(super) fn run(a: &SampleArgs) -> Result<()> {
    write_sample(
        &a.dir,
        &sample_params(a.frames, a.image_size, a.uv_size, a.proxy),
    )?;
    println!("wrote {} ({} frames)", a.dir.display(), a.frames);
    Ok(())
}
