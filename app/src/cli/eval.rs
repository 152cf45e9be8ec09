//! `fvv eval`: PSNR of renders of every capture and held-out camera
//! against the photographs, for λ = 1..λ_max and the best-camera baseline.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use fvv_core::eval::{
    EvalError, EvalParams, EvalReport, GroupPair, GroupStats, evaluate, evaluate_with,
};
use fvv_core::sequence::Sequence;
use fvv_core::texture::LinearImage;
use fvv_export::LayeredReadback;
use serde::Serialize;

use super::{BlendArgs, open_sequence_with, sequence_params};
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
    /// Samples per pixel side (odd): edge pixels are shaded per sample,
    /// the others once (coverage-aware anti-aliasing); 1 = off; 0 = match
    /// the photographs (3 where their silhouettes are anti-aliased, else 1).
    #[arg(long, default_value_t = EvalParams::default().samples)]
    pub samples: u32,
    /// Move each frame's proxy so its outlines follow the photographs'
    /// before building layers (silhouette consistency; frames whose
    /// outlines already agree are left as they are).
    #[arg(long)]
    pub refine_silhouettes: bool,
    /// Render from this layered package of the scene (decoded textures,
    /// quantised positions; its λ, size, k, γ and blend rule) as well as from the
    /// uncompressed layers, and report the PSNR the package loses.
    #[arg(long)]
    pub package: Option<PathBuf>,
}

/// Runs the evaluation with a progress bar.
pub(super) fn run_eval(seq: &Sequence, params: &EvalParams) -> Result<EvalReport> {
    let (pb, progress) = bar("eval");
    let report = evaluate(seq, params, &progress)?;
    pb.finish_and_clear();
    Ok(report)
}

pub(super) fn run(a: &EvalArgs) -> Result<()> {
    let seq = open_sequence_with(&a.scene, sequence_params(a.refine_silhouettes))?;
    let mut params = EvalParams {
        uv_size: a.uv_size,
        layers_max: a.layers_max,
        render: a.blend.render_params(),
        samples: a.samples,
        frame_step: a.frame_step,
        max_frames: a.max_frames,
        ..Default::default()
    };
    let (report, package) = match &a.package {
        None => (run_eval(&seq, &params)?, None),
        Some(path) => {
            let (r, p) = eval_package(&seq, path, &mut params)?;
            (r, Some(p))
        }
    };
    if a.json {
        let mut v = serde_json::to_value(&report)?;
        if let Some(o) = v.as_object_mut() {
            o.insert(
                "scene".into(),
                serde_json::Value::String(a.scene.display().to_string()),
            );
            if let Some(p) = &package {
                o.insert("package".into(), serde_json::to_value(p)?);
            }
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print_report(&a.scene.display().to_string(), &report);
        if let Some(p) = &package {
            print_package(p);
        }
    }
    Ok(())
}

/// What a package costs against the uncompressed layers (`package` in
/// `fvv eval --package --json`).
#[derive(Debug, Serialize)]
pub(super) struct PackageScore {
    /// The package file.
    path: String,
    /// Colour format of its layers.
    format: String,
    /// Bytes of the file.
    bytes: u64,
    /// Bytes per 10 s at its frame rate.
    bytes_per_10s: f64,
    /// λ, the package's layer count (the row compared).
    layers: usize,
    /// Mean held-out PSNR (capture where the scene has no held-out
    /// cameras) from the uncompressed layers, less the same from the
    /// package, at λ = `layers`.
    psnr_loss_db: f64,
    /// The same on capture cameras.
    psnr_loss_capture_db: Option<f64>,
    /// Scores from the uncompressed layers at λ = `layers`.
    uncompressed: GroupPair,
}

/// Evaluates `path` (a layered package of `seq`) and the uncompressed
/// layers with the package's λ, texture size, k, γ and blend rule, on the frames the
/// package holds; returns the package's report and what it loses.
fn eval_package(
    seq: &Sequence,
    path: &std::path::Path,
    params: &mut EvalParams,
) -> Result<(EvalReport, PackageScore)> {
    let mut rb = LayeredReadback::open(path, seq)?;
    let m = rb.manifest().clone();
    params.layers_max = m.layers as usize;
    params.uv_size = m.texture_size;
    params.render.k = m.blend.k as usize;
    params.render.gamma = m.blend.gamma;
    params.render.blend = fvv_player::player::blend_rule(m.blend.rule);
    // Frames 0, step, 2·step, … below the package's frame count.
    let step = params.frame_step.max(1);
    let held = (m.frame_count as usize).div_ceil(step);
    params.max_frames = Some(params.max_frames.map_or(held, |n| n.min(held)));
    let uncompressed = run_eval(seq, params)?;
    let (pb, progress) = bar("eval package");
    let mut source = |f: usize, base: Vec<glam::Vec3>, _: &[LinearImage]| {
        let frame = u32::try_from(f).map_err(|_| EvalError::Source {
            frame: f,
            message: "frame index beyond u32".into(),
        })?;
        rb.frame(frame, base).map_err(|e| EvalError::Source {
            frame: f,
            message: e.to_string(),
        })
    };
    let report = evaluate_with(seq, params, &progress, &mut source)?;
    pb.finish_and_clear();
    let row = |r: &EvalReport| r.per_layers.last().map(|l| l.scores.clone());
    let (Some(ours), Some(base)) = (row(&report), row(&uncompressed)) else {
        anyhow::bail!("no λ row evaluated");
    };
    let avg = |g: &Option<GroupStats>| g.as_ref().map(|g| g.psnr_avg);
    let loss = |a: Option<f64>, b: Option<f64>| a.zip(b).map(|(a, b)| a - b);
    let capture_loss = loss(avg(&base.capture), avg(&ours.capture));
    let psnr_loss_db = loss(avg(&base.heldout), avg(&ours.heldout))
        .or(capture_loss)
        .unwrap_or(0.0);
    let bytes = std::fs::metadata(path)?.len();
    let format = m
        .chunks
        .iter()
        .find_map(|c| c.texture.map(|t| format!("{:?}", t.format)))
        .unwrap_or_default();
    Ok((
        report,
        PackageScore {
            path: path.display().to_string(),
            format,
            bytes,
            bytes_per_10s: bytes as f64 / f64::from(m.frame_count.max(1))
                * f64::from(m.frame_rate)
                * 10.0,
            layers: m.layers as usize,
            psnr_loss_db,
            psnr_loss_capture_db: capture_loss,
            uncompressed: base,
        },
    ))
}

fn print_package(p: &PackageScore) {
    println!(
        "package {}: {} {:.2} MB ({:.1} MB per 10 s), λ = {}: {:.3} dB lost against the uncompressed layers{}",
        p.path,
        p.format,
        p.bytes as f64 / 1e6,
        p.bytes_per_10s / 1e6,
        p.layers,
        p.psnr_loss_db,
        p.psnr_loss_capture_db
            .map_or(String::new(), |c| format!(" ({c:.3} dB on capture views)"))
    );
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
    let part = |name: &str, p: &Option<fvv_core::eval::PartScores>| {
        if let Some(p) = p {
            let f = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.2}"));
            println!(
                "  {name:<9} all {} | band {} ({:.0}% of pixels) | interior {}",
                f(p.psnr),
                f(p.band),
                p.band_share * 100.0,
                f(p.interior)
            );
        }
    };
    println!(
        "where the error is ({} blend, {}×{} samples, λ = {}, pooled over frames, band {} px):",
        r.blend, r.samples, r.samples, r.layers, r.breakdown.band_px
    );
    part("capture", &r.breakdown.capture);
    part("held-out", &r.breakdown.heldout);
    println!("mask: {}", r.mask);
    println!(
        "time: layers {:.1} ms/frame, shading {:.1} ms/view, total {:.1} s",
        r.timing.layers_ms_per_frame, r.timing.render_ms_per_view, r.timing.total_s
    );
}
