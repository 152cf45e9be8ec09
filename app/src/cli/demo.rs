//! `fvv demo`: the headless pipeline on the built-in sample: generate it,
//! build layers, render every camera and a free viewpoint, report PSNR.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use clap::Args;
use glam::Vec3;

use fvv_core::eval::EvalParams;

use super::eval::{print_report, run_eval};
use super::render::RenderArgs;
use super::{BlendArgs, open_sequence};
use crate::console::{sample_params, write_sample};

/// `fvv demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Where the sample, layers and renders go.
    #[arg(long, default_value = "out/demo")]
    pub dir: PathBuf,
    /// Number of frames of the sample.
    #[arg(long, default_value_t = 60)]
    pub frames: usize,
    /// Evaluate every N-th frame.
    #[arg(long, default_value_t = 4)]
    pub frame_step: usize,
    /// Use the imperfectly tracked proxy.
    #[arg(long)]
    pub proxy: bool,
}

pub(super) fn run(a: &DemoArgs) -> Result<()> {
    let scene_dir = a.dir.join(if a.proxy { "sample-proxy" } else { "sample" });
    println!(
        "1/4 generating the built-in sample in {}",
        scene_dir.display()
    );
    let t = Instant::now();
    write_sample(&scene_dir, &sample_params(a.frames, 512, 1024, a.proxy))?;
    println!(
        "    {} frames in {:.1} s",
        a.frames,
        t.elapsed().as_secs_f64()
    );
    let seq = open_sequence(&scene_dir)?;
    println!(
        "2/4 building layers of every {}-th frame and rendering every camera",
        a.frame_step
    );
    let params = EvalParams {
        frame_step: a.frame_step,
        ..EvalParams::default()
    };
    let report = run_eval(&seq, &params)?;
    println!("3/4 rendering a free viewpoint of frame 0");
    super::render::run(&RenderArgs {
        scene: scene_dir.clone(),
        out: a.dir.join("render_free.png"),
        frame: 0,
        camera: None,
        eye: Some(Vec3::new(2.2, 1.6, 2.4)),
        target: Some(Vec3::new(0.0, 0.95, 0.0)),
        width: 800,
        height: 600,
        fov: 40.0,
        layers_dir: None,
        layers: Some(report.layers),
        uv_size: 1024,
        best_camera: false,
        blend: BlendArgs {
            k: 3,
            gamma: 0.7,
            blend: fvv_core::blend::BlendRule::default(),
        },
        samples: 0,
        refine_silhouettes: false,
    })?;
    println!("4/4 report");
    print_report(&scene_dir.display().to_string(), &report);
    Ok(())
}
