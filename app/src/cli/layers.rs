//! `fvv layers`: builds the λ texture layers of every frame and writes
//! them as a layer folder (`layers.json` and one PNG per layer and frame).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Result, bail};
use clap::Args;

use fvv_core::eval::EvalParams;
use fvv_core::layer_files::{LayerFolder, LayersManifest};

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
    // A folder of the same layers that a failed or interrupted run left is
    // resumed: only the frames it lacks are built.
    let folder = LayerFolder::open(
        &a.out,
        LayersManifest {
            scene: a.scene.display().to_string(),
            ..seq.manifest(a.uv_size, layers)
        },
    );
    let (pb, _) = bar("layers");
    pb.set_length(frames as u64);
    let (mut build_ms, mut built, mut kept) = (0.0, 0usize, 0usize);
    let mut failed = Vec::new();
    for f in 0..frames {
        pb.inc(1);
        if folder.contains(f) {
            kept += 1;
            continue;
        }
        // One bad frame does not stop the others: each is built on its own.
        let t = Instant::now();
        let stack = seq
            .positions(f)
            .and_then(|p| Ok((p, seq.capture_images(f)?)))
            .and_then(|(p, imgs)| seq.build_stack_from(a.uv_size, layers, &p, &imgs));
        match stack {
            Ok(stack) => {
                build_ms += t.elapsed().as_secs_f64() * 1e3;
                built += 1;
                folder.write(f, &stack)?;
            }
            Err(e) => {
                folder.fail(f, e.to_string())?;
                failed.push((f, e.to_string()));
            }
        }
    }
    let manifest = folder.finish(frames)?;
    pb.finish_and_clear();
    let ms = build_ms / built.max(1) as f64;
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
            "built": built,
            "kept": kept,
            "complete": manifest.complete,
            "failed": manifest.failed,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        if let Some(r) = &auto {
            println!("λ table on frames {:?} ({}):", r.frames, r.layers_rule);
            print_layer_table(r);
            println!("chose λ = {}", r.layers);
        }
        println!(
            "{} frames × {layers} layers at {}² in {} ({built} built, {ms:.1} ms/frame; {kept} kept from an earlier run)",
            manifest.frames.len(),
            a.uv_size,
            a.out.display()
        );
    }
    if !failed.is_empty() {
        for (f, e) in &failed {
            eprintln!("frame {f}: {e}");
        }
        bail!(
            "{} of {frames} frames could not be built (listed in {}); fix them and run again: only the missing frames are built",
            failed.len(),
            a.out.join("layers.json").display()
        );
    }
    Ok(())
}
