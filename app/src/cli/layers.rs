//! `fvv layers`: builds the λ texture layers of every frame and writes
//! them as a layer folder (`layers.json` and one PNG per layer and frame).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;

use fvv_core::eval::EvalParams;
use fvv_core::layer_files::{self, LayersManifest};

use super::eval::{print_layer_table, run_eval};
use super::{BlendArgs, open_sequence};
use crate::console::bar;

/// λ: a number, or `auto` to choose by held-out PSNR.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LayerCount {
    /// Exactly this many.
    Fixed(usize),
    /// Chosen by the held-out rule of `fvv eval`.
    Auto,
}

fn parse_layer_count(s: &str) -> Result<LayerCount, String> {
    if s == "auto" {
        return Ok(LayerCount::Auto);
    }
    match s.parse::<usize>() {
        Ok(n) if (1..=fvv_core::layers::MAX_LAYERS).contains(&n) => Ok(LayerCount::Fixed(n)),
        _ => Err(format!(
            "expected `auto` or 1..={}",
            fvv_core::layers::MAX_LAYERS
        )),
    }
}

/// `fvv layers`.
#[derive(Debug, Args)]
pub struct LayersArgs {
    /// Scene folder or its scene.json.
    pub scene: PathBuf,
    /// Output folder (layers.json and frame_NNNN/layer_K.png).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of layers λ, or `auto`.
    #[arg(long, default_value = "4", value_parser = parse_layer_count)]
    pub layers: LayerCount,
    /// UV texture size.
    #[arg(long, default_value_t = 1024)]
    pub uv_size: u32,
    /// Frames evaluated by `--layers auto` (spread over the sequence).
    #[arg(long, default_value_t = 6)]
    pub auto_frames: usize,
    /// Blending used by `--layers auto`.
    #[command(flatten)]
    pub blend: BlendArgs,
    /// Print a JSON summary instead of text.
    #[arg(long)]
    pub json: bool,
}

pub(super) fn run(a: &LayersArgs) -> Result<()> {
    let seq = open_sequence(&a.scene)?;
    let frames = seq.frames();
    let (count, auto) = match a.layers {
        LayerCount::Fixed(n) => (n, None),
        LayerCount::Auto => {
            let params = EvalParams {
                uv_size: a.uv_size,
                layers_max: 4,
                render: a.blend.render_params(),
                frame_step: (frames / a.auto_frames.max(1)).max(1),
                max_frames: Some(a.auto_frames.max(1)),
                ..Default::default()
            };
            let report = run_eval(&seq, &params)?;
            (report.layers, Some(report))
        }
    };
    let layers = count.min(seq.cameras().len());
    seq.atlas(a.uv_size)?;
    let manifest = LayersManifest {
        format: layer_files::FORMAT.into(),
        version: layer_files::VERSION,
        scene: a.scene.display().to_string(),
        layers,
        uv_size: a.uv_size,
        cameras: seq.camera_names(),
        frames: (0..frames).collect(),
        build: None,
    };
    let (pb, _) = bar("layers");
    pb.set_length(frames as u64);
    let mut build_ms = 0.0;
    for f in 0..frames {
        let positions = seq.positions(f)?;
        let images = seq.capture_images(f)?;
        let t = Instant::now();
        let stack = seq
            .build_stack_from(a.uv_size, layers, &positions, &images)
            .with_context(|| format!("frame {f}"))?;
        build_ms += t.elapsed().as_secs_f64() * 1e3;
        layer_files::write_stack(&a.out, f, &stack)?;
        pb.inc(1);
    }
    // The manifest goes last: a folder without one is an interrupted build.
    layer_files::write_manifest(&a.out, &manifest)?;
    pb.finish_and_clear();
    let ms = build_ms / frames.max(1) as f64;
    if a.json {
        let v = serde_json::json!({
            "out": a.out.display().to_string(),
            "layers": layers,
            "auto": auto.as_ref().map(|r| serde_json::json!({
                "rule": r.layers_rule,
                "per_layers": r.per_layers,
                "frames": r.frames,
            })),
            "uv_size": a.uv_size,
            "frames": frames,
            "build_ms_per_frame": ms,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        if let Some(r) = &auto {
            println!("λ table on frames {:?} ({}):", r.frames, r.layers_rule);
            print_layer_table(r);
            println!("chose λ = {}", r.layers);
        }
        println!(
            "wrote {frames} frames × {layers} layers at {}² to {} ({ms:.1} ms/frame to build)",
            a.uv_size,
            a.out.display()
        );
    }
    Ok(())
}
