//! `fvv bench views`: view-synthesis accuracy against run time, per blend
//! rule × samples per pixel × λ, on a scene (or the built-in sample).
//!
//! Accuracy: [`fvv_core::eval::evaluate`] with each rule and sample count
//! (PSNR of capture and held-out views, with the silhouette band and the
//! interior apart). Run time: one free 800×600 view (or as asked) of frame
//! 0 at λ = `layers_max`, rasterised and shaded, the median of `runs`,
//! each run alternated with one of the best-camera render at one sample,
//! so the ratio survives a noisy machine.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use glam::Vec3;
use serde::Serialize;

use fvv_core::blend::BlendRule;
use fvv_core::camera::Camera;
use fvv_core::eval::{EvalParams, PartScores, evaluate};
use fvv_core::mesh::centroid;
use fvv_core::progress::Progress;
use fvv_core::render::{BlendMode, RenderParams, ViewGeometry, render_view};
use fvv_core::sequence::{Sequence, SequenceParams};

use super::median;
use super::plot::{Baseline, Point, Scatter, scatter};
use crate::console::{sample_params, write_sample};

/// What `fvv bench views` measures on.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewsParams {
    /// Scene folder; the built-in sample (written to a temporary folder)
    /// when `None`.
    pub scene: Option<PathBuf>,
    /// Frames of the built-in sample.
    pub sample_frames: usize,
    /// Capture image size of the built-in sample.
    pub image_size: u32,
    /// Evaluate every N-th frame.
    pub frame_step: usize,
    /// UV size of the layers.
    pub uv_size: u32,
    /// Largest λ.
    pub layers_max: usize,
    /// Samples per pixel side compared.
    pub samples: Vec<u32>,
    /// Timed view size.
    pub width: u32,
    /// Timed view size.
    pub height: u32,
    /// Timed runs (median).
    pub runs: usize,
}

/// One rule × samples setting.
#[derive(Debug, Clone, Serialize)]
pub struct ViewsRow {
    /// Blend rule.
    pub blend: String,
    /// Samples per pixel side.
    pub samples: u32,
    /// Per λ: mean capture and held-out PSNR and where the error is.
    pub per_layers: Vec<LayerScores>,
    /// Median ms per free view at λ = `layers_max` (rasterise + shade).
    pub render_ms: f64,
    /// `render_ms` over the best-camera, one-sample render's, timed
    /// alternately with it.
    pub render_ratio: f64,
}

/// Scores at one λ.
#[derive(Debug, Clone, Serialize)]
pub struct LayerScores {
    /// λ.
    pub layers: usize,
    /// Mean over frames of the capture views' PSNR.
    pub capture: Option<f64>,
    /// Mean over frames of the held-out views' PSNR.
    pub heldout: Option<f64>,
    /// Capture views, pooled, band and interior.
    pub capture_parts: Option<PartScores>,
    /// Held-out views, pooled, band and interior.
    pub heldout_parts: Option<PartScores>,
}

/// The report.
#[derive(Debug, Clone, Serialize)]
pub struct ViewsBench {
    /// Scene measured.
    pub scene: String,
    /// Frames evaluated.
    pub frames: Vec<usize>,
    /// Best camera (top layer), one sample: mean capture PSNR.
    pub best_camera_capture: Option<f64>,
    /// … and held-out.
    pub best_camera_heldout: Option<f64>,
    /// Median ms of the best-camera render (the time baseline), over the
    /// medians timed beside each setting.
    pub best_camera_ms: f64,
    /// Timed view size.
    pub width: u32,
    /// Timed view size.
    pub height: u32,
    /// Threads of the pool.
    pub threads: usize,
    /// The settings.
    pub rows: Vec<ViewsRow>,
}

/// A free view of frame 0: as far from the figure as the first capture
/// camera, turned 30° from it and raised.
fn free_camera(seq: &Sequence, positions: &[Vec3], w: u32, h: u32) -> Result<Camera> {
    let target = centroid(positions);
    let c0 = seq.cameras()[0].centre() - target;
    let turn = glam::Quat::from_rotation_y(30f32.to_radians());
    let eye = target + turn * c0 + Vec3::Y * 0.3 * c0.length();
    Ok(Camera::look_at(
        "bench",
        w,
        h,
        40f32.to_radians(),
        eye,
        target,
    )?)
}

/// Median ms of `f` and of `base` over `runs` runs each, alternated so
/// both see the same machine.
fn time_beside(
    runs: usize,
    f: &mut dyn FnMut() -> Result<()>,
    base: &mut dyn FnMut() -> Result<()>,
) -> Result<(f64, f64)> {
    f()?;
    base()?;
    let (mut a, mut b) = (Vec::with_capacity(runs), Vec::with_capacity(runs));
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        f()?;
        a.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        base()?;
        b.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok((median(&a), median(&b)))
}

/// Runs the benchmark and writes `results.json`, `table.md` and
/// `plot.png` (held-out PSNR against render time) into `out`.
pub fn run(p: &ViewsParams, out: &Path) -> Result<ViewsBench> {
    let tmp = tempfile::tempdir().context("temporary folder")?;
    let scene = match &p.scene {
        Some(s) => s.clone(),
        None => {
            write_sample(
                tmp.path(),
                &sample_params(p.sample_frames, p.image_size, p.uv_size, false),
            )?;
            tmp.path().to_path_buf()
        }
    };
    let seq = Sequence::open(&scene, SequenceParams::default())
        .with_context(|| format!("opening {}", scene.display()))?;
    let positions = seq.positions(0)?;
    let photos = seq.capture_images(0)?;
    let stack = seq.build_stack_from(p.uv_size, p.layers_max, &positions, &photos)?;
    let cam = free_camera(&seq, &positions, p.width, p.height)?;
    let topo = &seq.scene().topology;
    let draw = |rp: &RenderParams, samples: u32| -> Result<()> {
        let geom = ViewGeometry::with_samples(&cam, topo, &positions, samples)?;
        render_view(&geom, &stack, seq.cameras(), rp)?;
        Ok(())
    };
    let best = RenderParams {
        mode: BlendMode::BestCamera,
        ..RenderParams::default()
    };
    let mut best_times = Vec::new();
    let mut rows = Vec::new();
    let mut frames = Vec::new();
    let mut best_scores = (None, None);
    for rule in BlendRule::ALL {
        for &samples in &p.samples {
            let params = EvalParams {
                uv_size: p.uv_size,
                layers_max: p.layers_max,
                frame_step: p.frame_step,
                samples,
                render: RenderParams {
                    blend: rule,
                    ..RenderParams::default()
                },
                ..EvalParams::default()
            };
            let r = evaluate(&seq, &params, &Progress::new())?;
            if samples == 1 && rule == BlendRule::default() {
                best_scores = (
                    r.best_camera.capture.as_ref().map(|g| g.psnr_avg),
                    r.best_camera.heldout.as_ref().map(|g| g.psnr_avg),
                );
            }
            frames.clone_from(&r.frames);
            let rp = RenderParams {
                blend: rule,
                ..RenderParams::default()
            };
            let (ms, base_ms) =
                time_beside(p.runs, &mut || draw(&rp, samples), &mut || draw(&best, 1))?;
            best_times.push(base_ms);
            rows.push(ViewsRow {
                blend: rule.name().into(),
                samples,
                per_layers: r
                    .per_layers
                    .iter()
                    .map(|l| LayerScores {
                        layers: l.layers,
                        capture: l.scores.capture.as_ref().map(|g| g.psnr_avg),
                        heldout: l.scores.heldout.as_ref().map(|g| g.psnr_avg),
                        capture_parts: l.breakdown.capture.clone(),
                        heldout_parts: l.breakdown.heldout.clone(),
                    })
                    .collect(),
                render_ms: ms,
                render_ratio: ms / base_ms,
            });
        }
    }
    let best_ms = median(&best_times);
    let bench = ViewsBench {
        scene: p
            .scene
            .as_ref()
            .map_or_else(|| "built-in sample".into(), |s| s.display().to_string()),
        frames,
        best_camera_capture: best_scores.0,
        best_camera_heldout: best_scores.1,
        best_camera_ms: best_ms,
        width: p.width,
        height: p.height,
        threads: rayon::current_num_threads(),
        rows,
    };
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    super::write_json(&out.join("results.json"), &bench)?;
    std::fs::write(out.join("table.md"), table(&bench))
        .with_context(|| format!("writing {}", out.join("table.md").display()))?;
    scatter(&plot_spec(&bench), 640, 400)?.save(out.join("plot.png"))?;
    Ok(bench)
}

fn f(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.2}"))
}

/// The report as a Markdown table.
#[must_use]
pub fn table(b: &ViewsBench) -> String {
    let mut s = format!(
        "View synthesis on {} (frames {:?}): PSNR (dB) per blend rule, samples per pixel side and λ; \
         band = within 2 px of a silhouette, pooled over frames; render = median ms of one {}×{} free view \
         at the largest λ ({} threads), and its ratio to the best-camera render timed alternately with it \
         ({:.1} ms, median).\n\n",
        b.scene, b.frames, b.width, b.height, b.threads, b.best_camera_ms
    );
    s += "| blend | samples | λ | capture | held-out | held-out band | held-out interior | render ms | ratio |\n";
    s += "|---|---|---|---|---|---|---|---|---|\n";
    for r in &b.rows {
        for l in &r.per_layers {
            let part = |p: &Option<PartScores>, band: bool| {
                f(p.as_ref()
                    .and_then(|p| if band { p.band } else { p.interior }))
            };
            let last = l.layers == r.per_layers.len();
            s += &format!(
                "| {} | {}×{} | {} | {} | {} | {} | {} | {} | {} |\n",
                r.blend,
                r.samples,
                r.samples,
                l.layers,
                f(l.capture),
                f(l.heldout),
                part(&l.heldout_parts, true),
                part(&l.heldout_parts, false),
                if last {
                    format!("{:.1}", r.render_ms)
                } else {
                    String::new()
                },
                if last {
                    format!("{:.2}", r.render_ratio)
                } else {
                    String::new()
                },
            );
        }
    }
    s += &format!(
        "| best camera | 1×1 | 1 | {} | {} | | | {:.1} | 1.00 |\n",
        f(b.best_camera_capture),
        f(b.best_camera_heldout),
        b.best_camera_ms
    );
    s
}

fn plot_spec(b: &ViewsBench) -> Scatter {
    let points = b
        .rows
        .iter()
        .filter_map(|r| {
            let y = r
                .per_layers
                .last()?
                .heldout
                .or(r.per_layers.last()?.capture)?;
            Some(Point {
                label: format!("{} {}×{}", r.blend, r.samples, r.samples),
                x: r.render_ms,
                y,
            })
        })
        .collect();
    let points: Vec<Point> = points;
    Scatter {
        title: format!("{}: held-out PSNR against render time", b.scene),
        x_label: format!("ms per {}×{} view", b.width, b.height),
        y_label: "held-out PSNR (dB)".into(),
        fronts: vec![super::plot::pareto_front(&points, true)],
        default: None,
        points,
        baselines: b
            .best_camera_heldout
            .map(|y| Baseline {
                label: "best camera".into(),
                y,
            })
            .into_iter()
            .collect(),
    }
}
