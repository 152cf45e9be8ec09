//! `fvv eval`: PSNR of renders of every capture and held-out camera
//! against the photographs, for λ = 1..λ_max and the best-camera baseline.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use fvv_core::eval::{EvalParams, EvalReport, GroupPair, GroupStats, evaluate};
use fvv_core::sequence::Sequence;

use super::{BlendArgs, open_sequence};
use crate::console::bar;

/// `fvv eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Scene folder or its scene.json.
    pub scene: PathBuf,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Evaluate every N-th frame.
    #[arg(long, default_value_t = 1)]
    pub frame_step: usize,
    /// Evaluate at most this many frames.
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// UV texture size of the layers.
    #[arg(long, default_value_t = 1024)]
    pub uv_size: u32,
    /// Largest λ in the table.
    #[arg(long, default_value_t = 4)]
    pub layers_max: usize,
    /// Blending.
    #[command(flatten)]
    pub blend: BlendArgs,
}

/// Runs the evaluation with a progress bar.
pub(super) fn run_eval(seq: &Sequence, params: &EvalParams) -> Result<EvalReport> {
    let (pb, progress) = bar("eval");
    let report = evaluate(seq, params, &progress)?;
    pb.finish_and_clear();
    Ok(report)
}

pub(super) fn run(a: &EvalArgs) -> Result<()> {
    let seq = open_sequence(&a.scene)?;
    let params = EvalParams {
        uv_size: a.uv_size,
        layers_max: a.layers_max,
        render: a.blend.render_params(),
        frame_step: a.frame_step,
        max_frames: a.max_frames,
        ..Default::default()
    };
    let report = run_eval(&seq, &params)?;
    if a.json {
        let mut v = serde_json::to_value(&report)?;
        if let Some(o) = v.as_object_mut() {
            o.insert(
                "scene".into(),
                serde_json::Value::String(a.scene.display().to_string()),
            );
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print_report(&a.scene.display().to_string(), &report);
    }
    Ok(())
}

fn fmt_group(g: &Option<GroupStats>) -> String {
    match g {
        Some(g) => format!("{:6.2} {:6.2} {:6.2}", g.psnr_avg, g.psnr_max, g.psnr_min),
        None => format!("{:>20}", "-"),
    }
}

/// The λ table: avg/max/min PSNR per λ and for the best camera.
pub(super) fn print_layer_table(r: &EvalReport) {
    println!(
        "  {:<12} {:>20}   {:>20}",
        "", "capture avg/max/min", "held-out avg/max/min"
    );
    let row = |name: String, p: &GroupPair| {
        println!(
            "  {name:<12} {}   {}",
            fmt_group(&p.capture),
            fmt_group(&p.heldout)
        )
    };
    for l in &r.per_layers {
        row(format!("λ = {}", l.layers), &l.scores);
    }
    row("best camera".into(), &r.best_camera);
}

/// Prints an evaluation report for people.
pub(super) fn print_report(name: &str, r: &EvalReport) {
    println!(
        "{name}: {} frames evaluated, UV {}², k = {}, γ = {}",
        r.frames.len(),
        r.uv_size,
        r.k,
        r.gamma
    );
    println!("PSNR (dB) over the figure, per-frame avg/max/min:");
    print_layer_table(r);
    println!("λ = {} chosen ({})", r.layers, r.layers_rule);
    let avg = |g: &Option<GroupStats>| {
        g.as_ref()
            .map_or("-".into(), |g| format!("{:.2}", g.psnr_avg))
    };
    println!(
        "capture {} dB, held-out {} dB at λ = {}",
        avg(&r.chosen.capture),
        avg(&r.chosen.heldout),
        r.layers
    );
    println!("mask: {}", r.mask);
    println!(
        "time: layers {:.1} ms/frame, shading {:.1} ms/view, total {:.1} s",
        r.timing.layers_ms_per_frame, r.timing.render_ms_per_view, r.timing.total_s
    );
}
