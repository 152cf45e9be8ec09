//! `fvv propagate`: keyframe labels carried through a scene, written as
//! label maps, optionally scored against the scene's ground truth beside
//! two baselines (copying the first keyframe; a hard nearest-neighbour
//! warp along the frame-to-frame flow).

use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use image::RgbaImage;
use serde_json::json;

use fvv_core::camera::Camera;
use fvv_core::flow::{flow_with_confidence, gray_from_rgba};
use fvv_core::labels::{LabelMap, read_label_png, write_label_png};
use fvv_core::layers::{LayerParams, UvAtlas, build_layers, seam_pairs};
use fvv_core::metrics::{LabelScores, label_scores};
use fvv_core::propagate::{PropagateParams, hard_warp, propagate};
use fvv_core::raster::NO_TRI;
use fvv_core::scene::Scene;

use crate::cli::{PropagateArgs, load_capture, progress_bar};

/// Builds frame f's top layer at the atlas size.
pub fn top_layer(
    scene: &Scene,
    atlas: &UvAtlas,
    cams: &[Camera],
    f: usize,
) -> Result<RgbaImage, String> {
    let positions = scene.load_positions(f).map_err(|e| e.to_string())?;
    let images = load_capture(scene, f).map_err(|e| e.to_string())?;
    let params = LayerParams {
        layers: 1,
        ..LayerParams::default()
    };
    let stack = build_layers(atlas, &scene.topology, &positions, cams, &images, &params)
        .map_err(|e| e.to_string())?;
    stack
        .layers
        .into_iter()
        .next()
        .ok_or_else(|| "empty layer stack".to_string())
}

/// What [`propagate`] needs of a scene's UV layout at one size (the
/// studio's propagation job builds it with this).
pub(crate) struct Charts {
    /// The capture cameras, in capture order.
    pub cams: Vec<Camera>,
    /// The atlas the top layers are built on.
    pub atlas: UvAtlas,
    /// Texels inside a UV chart.
    pub covered: Vec<bool>,
    /// Texel pairs that are neighbours across UV seams.
    pub seams: Vec<(u32, u32)>,
}

/// The UV layout of `scene` at `size`² texels.
pub(crate) fn charts(scene: &Scene, size: u32) -> Result<Charts, String> {
    let cams = scene
        .capture
        .iter()
        .map(|&i| scene.cameras[i].clone())
        .collect();
    let atlas = UvAtlas::new(&scene.topology, size, 8).map_err(|e| e.to_string())?;
    let covered = atlas.texels.tri.iter().map(|&t| t != NO_TRI).collect();
    let seams = seam_pairs(&scene.topology, size);
    Ok(Charts {
        cams,
        atlas,
        covered,
        seams,
    })
}

/// Scores of one method over the frames: per frame, and at the last frame
/// also per material (IoU by material id).
fn summary(per_frame: &[(usize, LabelScores)]) -> serde_json::Value {
    let n = per_frame.len().max(1) as f64;
    let last = per_frame.last().map(|(f, s)| {
        let materials: serde_json::Map<String, serde_json::Value> = s
            .per_material
            .iter()
            .map(|(id, iou)| (id.to_string(), json!(iou)))
            .collect();
        json!({"frame": f, "miou": s.miou, "boundary_f": s.boundary_f, "per_material": materials})
    });
    json!({
        "last_frame": last,
        "mean": {
            "miou": per_frame.iter().map(|p| p.1.miou).sum::<f64>() / n,
            "boundary_f": per_frame.iter().map(|p| p.1.boundary_f).sum::<f64>() / n,
        },
        "per_frame": per_frame
            .iter()
            .map(|(f, s)| json!({"frame": f, "miou": s.miou, "boundary_f": s.boundary_f}))
            .collect::<Vec<_>>(),
    })
}

/// Runs `fvv propagate`; returns the JSON report (printed with `--score`).
pub fn run(a: &PropagateArgs) -> Result<serde_json::Value> {
    let scene =
        Scene::open(&a.scene).with_context(|| format!("opening scene {}", a.scene.display()))?;
    let mut keyframes = BTreeMap::new();
    for (f, p) in &a.keyframes {
        let m = read_label_png(p)?;
        keyframes.insert(*f, m);
    }
    let Some(size) = keyframes.values().next().map(|k| k.width) else {
        bail!("give at least one --keyframe");
    };
    if keyframes
        .values()
        .any(|k| k.width != size || k.height != size)
    {
        bail!("keyframe label maps must be square and all the same size");
    }
    let Charts {
        cams,
        atlas,
        covered,
        seams,
    } = charts(&scene, size).map_err(anyhow::Error::msg)?;
    let params = PropagateParams::preset(a.preset.preset());
    let frames = scene.frames();
    let pb = progress_bar(frames, "propagate");
    // Building the top layers is the layer builder's work, not the
    // propagation's: it is timed apart and reported beside.
    let layer_time = std::sync::Mutex::new(0.0f64);
    let top = |f: usize| {
        let t = Instant::now();
        let r = top_layer(&scene, &atlas, &cams, f);
        *layer_time
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner) += t.elapsed().as_secs_f64();
        r
    };
    let t = Instant::now();
    let results = propagate(
        frames,
        0..frames,
        &top,
        &covered,
        &seams,
        &keyframes,
        &params,
        &|_, _| pb.inc(1),
        &AtomicBool::new(false),
    )?;
    let layers_s = *layer_time
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let ms = (t.elapsed().as_secs_f64() - layers_s) * 1e3 / frames as f64;
    let layers_ms = layers_s * 1e3 / frames as f64;
    pb.finish_and_clear();
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    for (f, r) in results.iter().enumerate() {
        write_label_png(&a.out.join(format!("frame_{f:04}.png")), &r.labels)?;
    }
    let mut report = json!({
        "scene": a.scene.display().to_string(),
        "frames": frames,
        "uv_size": size,
        "preset": format!("{:?}", a.preset).to_lowercase(),
        "ms_per_frame": ms,
        "layers_ms_per_frame": layers_ms,
        "confidence": results.iter().map(|r| r.confidence).collect::<Vec<_>>(),
    });
    if a.score {
        let first = keyframes
            .values()
            .next()
            .cloned()
            .unwrap_or_else(|| LabelMap::new(size, size));
        let mut ours = Vec::new();
        let mut copy = Vec::new();
        let mut warp = Vec::new();
        let mut hard = first.clone();
        let mut prev_top: Option<RgbaImage> = None;
        let flow_params = params.flow.clone();
        let pb = progress_bar(frames, "score");
        for (f, r) in results.iter().enumerate() {
            let Some(truth) = scene.load_labels(f)? else {
                bail!("the scene has no labels_uv ground truth to score against");
            };
            if truth.width != size || truth.height != size {
                bail!(
                    "labels_uv is {}x{} but the keyframes are {size}²",
                    truth.width,
                    truth.height
                );
            }
            let cur = top(f).map_err(anyhow::Error::msg)?;
            if let Some(p) = &prev_top {
                let (cg, cv) = gray_from_rgba(&cur);
                let (pg, pv) = gray_from_rgba(p);
                let flow = flow_with_confidence(&cg, &cv, &pg, &pv, &flow_params)?;
                hard = hard_warp(&hard, &flow);
                for (h, &c) in hard.ids.iter_mut().zip(&covered) {
                    if !c {
                        *h = 0;
                    }
                }
            }
            prev_top = Some(cur);
            let s = label_scores(&r.labels, &truth, 2)?;
            ours.push((f, s));
            let s = label_scores(&first, &truth, 2)?;
            copy.push((f, s));
            let s = label_scores(&hard, &truth, 2)?;
            warp.push((f, s));
            pb.inc(1);
        }
        pb.finish_and_clear();
        if let Some(o) = report.as_object_mut() {
            o.insert("ours".into(), summary(&ours));
            o.insert("copy".into(), summary(&copy));
            o.insert("hard_warp".into(), summary(&warp));
        }
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "wrote {frames} label maps to {} ({ms:.1} ms/frame)",
            a.out.display()
        );
    }
    Ok(report)
}

/// `fvv bench propagate`: the built-in sample with tracking drift, its
/// frame 0 ground truth as the only keyframe, every preset scored against
/// the per-frame truth. Writes `table.md`, `report.json` and `plot.png`
/// (ms/frame on x, last-frame mIoU on y, one dot per preset) to `out`.
pub fn bench(frames: usize, uv_size: u32, out: &std::path::Path) -> Result<serde_json::Value> {
    let scene_dir = out.join("sample-proxy");
    // Reuse a sample written by an earlier run only if it is the one asked for.
    let fits = Scene::open(&scene_dir).is_ok_and(|s| {
        s.frames() == frames
            && s.load_labels(0)
                .ok()
                .flatten()
                .is_some_and(|l| l.width == uv_size)
    });
    if !fits {
        if scene_dir.exists() {
            std::fs::remove_dir_all(&scene_dir)
                .with_context(|| format!("removing the old {}", scene_dir.display()))?;
        }
        crate::cli::write_sample(&scene_dir, frames, 512, uv_size, true)?;
    }
    let scene = Scene::open(&scene_dir)?;
    let Some(key) = scene.load_labels(0)? else {
        bail!("the sample has no labels_uv");
    };
    let key_path = out.join("keyframe_0000.png");
    write_label_png(&key_path, &key)?;
    let mut rows = Vec::new();
    for preset in [
        crate::cli::PresetArg::Fast,
        crate::cli::PresetArg::Medium,
        crate::cli::PresetArg::Accurate,
    ] {
        let args = PropagateArgs {
            scene: scene_dir.clone(),
            keyframes: vec![(0, key_path.clone())],
            out: out.join(format!("labels-{preset:?}").to_lowercase()),
            preset,
            score: true,
        };
        rows.push(run(&args)?);
    }
    let mut table = String::from(
        "| preset | ms/frame | last-frame mIoU | last-frame boundary F | copy mIoU | copy boundary F | hard-warp mIoU | hard-warp boundary F |\n|---|---|---|---|---|---|---|---|\n",
    );
    let mut points = Vec::new();
    for r in &rows {
        let get = |m: &str, k: &str| r[m]["last_frame"][k].as_f64().unwrap_or(f64::NAN);
        let ms = r["ms_per_frame"].as_f64().unwrap_or(f64::NAN);
        table.push_str(&format!(
            "| {} | {ms:.1} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} |\n",
            r["preset"].as_str().unwrap_or("?"),
            get("ours", "miou"),
            get("ours", "boundary_f"),
            get("copy", "miou"),
            get("copy", "boundary_f"),
            get("hard_warp", "miou"),
            get("hard_warp", "boundary_f"),
        ));
        points.push((ms, get("ours", "miou")));
    }
    // IoU per material at the last frame, ours beside the copy baseline.
    if let Some(first) = rows.first() {
        let ids: Vec<String> = first["ours"]["last_frame"]["per_material"]
            .as_object()
            .map(|m| m.keys().cloned().collect())
            .unwrap_or_default();
        table.push_str(&format!(
            "\nLast-frame IoU per material id:\n\n| preset | method | {} |\n|---|---|{}\n",
            ids.join(" | "),
            "---|".repeat(ids.len())
        ));
        for r in &rows {
            for method in ["ours", "copy"] {
                let cells: Vec<String> = ids
                    .iter()
                    .map(|id| {
                        let v = r[method]["last_frame"]["per_material"][id].as_f64();
                        v.map_or("–".into(), |v| format!("{v:.4}"))
                    })
                    .collect();
                table.push_str(&format!(
                    "| {} | {method} | {} |\n",
                    r["preset"].as_str().unwrap_or("?"),
                    cells.join(" | ")
                ));
            }
        }
    }
    std::fs::write(out.join("table.md"), &table)?;
    plot(&points).save(out.join("plot.png"))?;
    let report = json!({"frames": frames, "uv_size": uv_size, "presets": rows});
    std::fs::write(
        out.join("report.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    print!("{table}");
    Ok(report)
}

/// Run time against accuracy: x = ms/frame from 0 to the largest, y = mIoU
/// from the smallest (or 0.9) to 1. Axes in grey, presets as red dots.
fn plot(points: &[(f64, f64)]) -> RgbaImage {
    let (w, h, m) = (480u32, 320u32, 30.0f64);
    let mut img = RgbaImage::from_pixel(w, h, image::Rgba([255, 255, 255, 255]));
    let xmax = points.iter().map(|p| p.0).fold(1.0, f64::max) * 1.1;
    let ymin = points.iter().map(|p| p.1).fold(0.9, f64::min);
    let sx = |x: f64| (m + x / xmax * (w as f64 - 2.0 * m)) as i64;
    let sy =
        |y: f64| (h as f64 - m - (y - ymin) / (1.0 - ymin).max(1e-9) * (h as f64 - 2.0 * m)) as i64;
    let mut put = |x: i64, y: i64, c: [u8; 4]| {
        if x >= 0 && y >= 0 && (x as u32) < w && (y as u32) < h {
            img.put_pixel(x as u32, y as u32, image::Rgba(c));
        }
    };
    for x in sx(0.0)..=sx(xmax) {
        put(x, sy(ymin), [120, 120, 120, 255]);
        put(x, sy(1.0), [220, 220, 220, 255]);
    }
    for y in sy(1.0)..=sy(ymin) {
        put(sx(0.0), y, [120, 120, 120, 255]);
    }
    for &(x, y) in points {
        let (cx, cy) = (sx(x), sy(y));
        for dy in -4..=4 {
            for dx in -4..=4 {
                if dx * dx + dy * dy <= 16 {
                    put(cx + dx, cy + dy, [210, 40, 40, 255]);
                }
            }
        }
    }
    img
}
