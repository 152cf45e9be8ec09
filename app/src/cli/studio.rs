//! `fvv studio`: opens the editor, writing the built-in sample first when
//! no scene is given.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use crate::console::{sample_params, write_sample};

/// `fvv studio`.
#[derive(Debug, Args)]
pub struct StudioArgs {
    /// A scene folder or a project folder; the built-in sample if absent.
    pub path: Option<PathBuf>,
    /// Where the built-in sample is written when no path is given.
    #[arg(long, default_value = "out/studio/sample")]
    pub sample_dir: PathBuf,
    /// The project's scene at a new place (the scene folder moved); the
    /// project records it when saved.
    #[arg(long, requires = "path")]
    pub scene: Option<PathBuf>,
    /// Where the relit preview is computed: the WGSL pass on a hardware
    /// GPU and the CPU reference on a software rasteriser (auto), or
    /// always one of them.
    #[arg(long, value_enum, default_value_t = crate::studio::RelightOn::Auto)]
    pub relight: crate::studio::RelightOn,
}

pub(super) fn run(a: &StudioArgs) -> Result<()> {
    let path = match &a.path {
        Some(p) => p.clone(),
        None => {
            if !a.sample_dir.join("scene.json").exists() {
                println!("writing the built-in sample to {}", a.sample_dir.display());
                write_sample(&a.sample_dir, &sample_params(60, 512, 1024, false))?;
            }
            a.sample_dir.clone()
        }
    };
    crate::studio::run(Some(path), a.scene.clone(), a.relight)
}
