//! `fvv relight-eval`: estimate materials and detail maps from the capture,
//! relight under the scene's novel light and score the held-out cameras
//! against their relit photographs, beside the unrelit and material-only
//! baselines.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

use fvv_core::relight::{LabelSource, RelightEvalParams, RelightEvalReport, relight_eval};

use super::{BlendArgs, open_sequence};
use crate::console::bar;

/// `fvv relight-eval`.
#[derive(Debug, Args)]
pub struct RelightEvalArgs {
    /// Scene folder or its scene.json.
    pub scene: PathBuf,
    /// Folder of label maps `frame_NNNN.png` (as `fvv propagate` writes);
    /// the scene's own `labels_uv` if left out.
    #[arg(long)]
    pub labels: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Evaluate every N-th frame.
    #[arg(long, default_value_t = 1)]
    pub frame_step: usize,
    /// Evaluate at most this many frames.
    #[arg(long)]
    pub max_frames: Option<usize>,
    /// UV texture size of layers, labels and detail maps.
    #[arg(long, default_value_t = 1024)]
    pub uv_size: u32,
    /// Layers per frame (λ; 2 or more lets i_s be estimated).
    #[arg(long, default_value_t = 3)]
    pub layers: usize,
    /// Detail filter cutoff: σ of the low-pass in texels (default: a
    /// sixteenth of the UV size, see `relight::DEFAULT_SIGMA_SHARE`).
    #[arg(long)]
    pub sigma: Option<f32>,
    /// Frames the materials are estimated from.
    #[arg(long, default_value_t = 4)]
    pub estimate_frames: usize,
    /// Keep the capture shading in the detail source (the method's own
    /// high-pass of the top layer) instead of dividing it out.
    #[arg(long)]
    pub no_deshade: bool,
    /// Take each texel's diffuse colour from the top layer alone instead of
    /// the median over the layers.
    #[arg(long)]
    pub top_layer_only: bool,
    /// Leave the chart gutters as the layers filled them (nearest chart
    /// texel) instead of continuing each material across UV seams before
    /// the detail filter.
    #[arg(long)]
    pub no_seam_fill: bool,
    /// Ambient share of the capture light (i_a, with i_d = 1 − i_a) instead
    /// of the scene's strengths or the estimate.
    #[arg(long)]
    pub ambient: Option<f32>,
    /// Write the first evaluated frame's renders and photographs here (PNG).
    #[arg(long)]
    pub dump: Option<PathBuf>,
    /// True albedo texture over the scene's UV square (8-bit sRGB), to
    /// score the estimated albedo map.
    #[arg(long)]
    pub albedo_truth: Option<PathBuf>,
    /// Blending of the unrelit baseline.
    #[command(flatten)]
    pub blend: BlendArgs,
}

pub(super) fn run(a: &RelightEvalArgs) -> Result<()> {
    let seq = open_sequence(&a.scene)?;
    let mut params = RelightEvalParams {
        uv_size: a.uv_size,
        layers: a.layers,
        render: a.blend.render_params(),
        estimate_frames: a.estimate_frames,
        frame_step: a.frame_step,
        max_frames: a.max_frames,
        dump: a.dump.clone(),
        albedo_truth: a.albedo_truth.clone(),
        strengths: a.ambient.map(|ia| (ia, 1.0 - ia)),
        ..Default::default()
    };
    params.estimate.detail.sigma = a
        .sigma
        .unwrap_or(fvv_core::relight::default_sigma(a.uv_size));
    params.estimate.deshade = !a.no_deshade;
    params.estimate.layer_median = !a.top_layer_only;
    params.estimate.seam_fill = !a.no_seam_fill;
    let source = a
        .labels
        .clone()
        .map_or(LabelSource::Scene, LabelSource::Folder);
    let (pb, progress) = bar("relight-eval");
    let report = relight_eval(&seq, &source, &params, &progress)?;
    pb.finish_and_clear();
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

fn print_report(name: &str, r: &RelightEvalReport) {
    println!(
        "{name}: {} frames, {} held-out cameras, UV {}², λ = {}, detail σ = {} texels",
        r.frames.len(),
        r.per_camera.len(),
        r.uv_size,
        r.layers,
        r.detail_sigma
    );
    println!(
        "capture light: ambient {:.3}, diffuse {:.3} ({})",
        r.capture_lighting.ambient,
        r.capture_lighting.diffuse,
        if r.strengths_estimated {
            "estimated from the images, normalised to sum 1"
        } else {
            "given by the scene"
        }
    );
    println!("  id  texels      k_d (linear)            i_s     ρ   pairs");
    for m in &r.materials {
        let kd = m.params.kd;
        println!(
            "  {:>2} {:>7}  ({:.3}, {:.3}, {:.3})  {:.4}  {:.2} {:>7}",
            m.id, m.texels, kd.x, kd.y, kd.z, m.params.is, m.params.rho, m.specular_pairs
        );
    }
    println!("PSNR (dB) over the figure, held-out cameras:");
    println!(
        "  {:<10} {:>7} {:>8} {:>9} {:>9} {:>8}",
        "", "ours", "unrelit", "material", "ours@cap", "layered"
    );
    let row = |name: &str, s: &fvv_core::relight::RelightScores| {
        println!(
            "  {name:<10} {:>7.2} {:>8.2} {:>9.2} {:>9.2} {:>8.2}",
            s.ours, s.unrelit, s.material_only, s.capture_light, s.layered
        );
    };
    for c in &r.per_camera {
        row(&c.camera, &c.psnr);
    }
    row("mean", &r.psnr);
    if let Some(al) = &r.albedo {
        println!(
            "albedo map vs truth over {} texels (linear): {:.2} dB as estimated, {:.2} dB after gain {:.3}; flat k_d {:.2} dB after its gain",
            al.texels, al.psnr, al.psnr_gain_fitted, al.gain, al.psnr_material_only_gain_fitted
        );
    }
    println!("mask: {}", r.mask);
    println!("time: {:.1} s", r.total_s);
}
