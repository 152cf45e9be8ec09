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
use fvv_core::raster::{NO_TRI, rasterize_uv};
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

/// What [`propagate`] needs of a scene's UV layout on a label grid of
/// `width` × `height` texels (the studio's propagation job builds it with
/// this too).
pub(crate) struct Charts {
    /// The capture cameras, in capture order.
    pub cams: Vec<Camera>,
    /// The atlas the top layers are built on: square, the grid's larger
    /// side.
    pub atlas: UvAtlas,
    /// Label grid width.
    pub width: u32,
    /// Label grid height.
    pub height: u32,
    /// Texels of the label grid inside a UV chart.
    pub covered: Vec<bool>,
    /// Texel pairs of the label grid that are neighbours across UV seams.
    pub seams: Vec<(u32, u32)>,
}

impl Charts {
    /// Frame f's top layer on the label grid: built on the atlas, then,
    /// when the grid is not square, resampled to it ([`resample_layer`]).
    pub fn top(&self, scene: &Scene, f: usize) -> Result<RgbaImage, String> {
        let top = top_layer(scene, &self.atlas, &self.cams, f)?;
        Ok(if top.dimensions() == (self.width, self.height) {
            top
        } else {
            resample_layer(&top, self.width, self.height)
        })
    }
}

/// The UV layout of `scene` on a `width` × `height` label grid.
pub(crate) fn charts(scene: &Scene, width: u32, height: u32) -> Result<Charts, String> {
    let cams = scene
        .capture
        .iter()
        .map(|&i| scene.cameras[i].clone())
        .collect();
    let atlas = UvAtlas::new(&scene.topology, width.max(height), 8).map_err(|e| e.to_string())?;
    let covered = if width == height {
        atlas.texels.tri.iter().map(|&t| t != NO_TRI).collect()
    } else {
        rasterize_uv(&scene.topology.uvs, &scene.topology.tri_uvs, width, height)
            .tri
            .iter()
            .map(|&t| t != NO_TRI)
            .collect()
    };
    let seams = seam_pairs(&scene.topology, width, height);
    Ok(Charts {
        cams,
        atlas,
        width,
        height,
        covered,
        seams,
    })
}

/// A top layer resampled to `width` × `height` over the same UV square:
/// colour bilinear over the taps with data, alpha (the camera map) from
/// the tap with data nearest the sample; alpha 0 where no tap has data.
fn resample_layer(src: &RgbaImage, width: u32, height: u32) -> RgbaImage {
    let (sw, sh) = (src.width() as f32, src.height() as f32);
    let (mx, my) = (src.width() - 1, src.height() - 1);
    RgbaImage::from_fn(width, height, |x, y| {
        let fx = ((x as f32 + 0.5) * sw / width as f32 - 0.5).clamp(0.0, mx as f32);
        let fy = ((y as f32 + 0.5) * sh / height as f32 - 0.5).clamp(0.0, my as f32);
        let (x0, y0) = (fx.floor() as u32, fy.floor() as u32);
        let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
        let mut rgb = [0.0f32; 3];
        let (mut wsum, mut best, mut alpha) = (0.0f32, 0.0f32, 0u8);
        for (dx, dy, wt) in [
            (0, 0, (1.0 - tx) * (1.0 - ty)),
            (1, 0, tx * (1.0 - ty)),
            (0, 1, (1.0 - tx) * ty),
            (1, 1, tx * ty),
        ] {
            let p = src.get_pixel((x0 + dx).min(mx), (y0 + dy).min(my)).0;
            if p[3] == 0 {
                continue;
            }
            for (c, v) in rgb.iter_mut().zip(p) {
                *c += wt * f32::from(v);
            }
            wsum += wt;
            if wt >= best {
                (best, alpha) = (wt, p[3]);
            }
        }
        if wsum <= 0.0 {
            return image::Rgba([0, 0, 0, 0]);
        }
        let c = rgb.map(|v| (v / wsum).round().clamp(0.0, 255.0) as u8);
        image::Rgba([c[0], c[1], c[2], alpha])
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
    let Some((width, height)) = keyframes.values().next().map(|k| (k.width, k.height)) else {
        bail!("give at least one --keyframe");
    };
    if keyframes
        .values()
        .any(|k| k.width != width || k.height != height)
    {
        bail!("keyframe label maps must all be the same size");
    }
    let layout = charts(&scene, width, height).map_err(anyhow::Error::msg)?;
    let mut params = PropagateParams::preset(a.preset.preset());
    if let Some(w) = a.anchor {
        params.anchor = w;
    }
    if let Some(n) = a.anchor_every {
        params.anchor_every = n;
    }
    let frames = scene.frames();
    let pb = progress_bar(frames, "propagate");
    // Building the top layers is the layer builder's work, not the
    // propagation's: it is timed apart and reported beside.
    let layer_time = std::sync::Mutex::new(0.0f64);
    let top = |f: usize| {
        let t = Instant::now();
        let r = layout.top(&scene, f);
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
        &layout.covered,
        &layout.seams,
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
        "uv_size": width.max(height),
        "label_size": [width, height],
        "preset": format!("{:?}", a.preset).to_lowercase(),
        "anchor": params.anchor,
        "anchor_every": params.anchor_every,
        "ms_per_frame": ms,
        "layers_ms_per_frame": layers_ms,
        "confidence": results.iter().map(|r| r.confidence).collect::<Vec<_>>(),
    });
    if a.score {
        let first = keyframes
            .values()
            .next()
            .cloned()
            .unwrap_or_else(|| LabelMap::new(width, height));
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
            if truth.width != width || truth.height != height {
                bail!(
                    "labels_uv is {}x{} but the keyframes are {width}x{height}",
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
                for (h, &c) in hard.ids.iter_mut().zip(&layout.covered) {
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
            anchor: None,
            anchor_every: None,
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
        points.push((
            r["preset"].as_str().unwrap_or("?").to_string(),
            ms,
            get("ours", "miou"),
            get("copy", "miou"),
        ));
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

/// Run time against accuracy, one labelled red dot per preset (name, x =
/// ms/frame, y = last-frame mIoU), with the copy baseline's mIoU as a grey
/// line; axes with ticks.
fn plot(points: &[(String, f64, f64, f64)]) -> RgbaImage {
    let (w, h) = (640i64, 400i64);
    let (left, right, top, bottom) = (70i64, 20i64, 30i64, 50i64);
    let mut img = RgbaImage::from_pixel(w as u32, h as u32, image::Rgba([255, 255, 255, 255]));
    let xmax = nice_ceil(points.iter().map(|p| p.1).fold(1.0, f64::max) * 1.1);
    let copy = points.first().map_or(f64::NAN, |p| p.3);
    let lowest = points.iter().map(|p| p.2).fold(copy, f64::min);
    let ymin = ((lowest - 0.002) * 200.0).floor() / 200.0;
    let ymin = if ymin.is_finite() {
        ymin.min(0.995)
    } else {
        0.9
    };
    let sx = |x: f64| left + (x / xmax * (w - left - right) as f64) as i64;
    let sy = |y: f64| h - bottom - ((y - ymin) / (1.0 - ymin) * (h - top - bottom) as f64) as i64;
    let grey = [120, 120, 120, 255];
    let light = [225, 225, 225, 255];
    for i in 0..=4 {
        let x = xmax * f64::from(i) / 4.0;
        let y = ymin + (1.0 - ymin) * f64::from(i) / 4.0;
        line(&mut img, (sx(x), top), (sx(x), h - bottom), light);
        line(&mut img, (left, sy(y)), (w - right, sy(y)), light);
        text(
            &mut img,
            sx(x) - 8,
            h - bottom + 8,
            &format!("{x:.0}"),
            grey,
        );
        text(&mut img, 8, sy(y) - 5, &format!("{y:.3}"), grey);
    }
    line(&mut img, (left, h - bottom), (w - right, h - bottom), grey);
    line(&mut img, (left, top), (left, h - bottom), grey);
    text(&mut img, w / 2 - 40, h - 22, "MS/FRAME", grey);
    text(&mut img, 8, 8, "LAST-FRAME MIOU", grey);
    if copy.is_finite() && copy >= ymin {
        let y = sy(copy);
        for x in (left..w - right).step_by(8) {
            line(&mut img, (x, y), (x + 4, y), grey);
        }
        text(&mut img, w - right - 40, y - 14, "COPY", grey);
    }
    for (n, (name, x, y, _)) in points.iter().enumerate() {
        let (cx, cy) = (sx(*x), sy(*y));
        for dy in -4..=4 {
            for dx in -4..=4 {
                if dx * dx + dy * dy <= 16 {
                    put(&mut img, cx + dx, cy + dy, [210, 40, 40, 255]);
                }
            }
        }
        // Labels alternate below and above their dots, so close presets stay legible.
        let ly = if n % 2 == 0 { cy + 8 } else { cy - 18 };
        text(
            &mut img,
            cx + 8,
            ly,
            &name.to_uppercase(),
            [150, 20, 20, 255],
        );
    }
    img
}

/// A round number (1, 2 or 5 times a power of ten) at or above `v`.
fn nice_ceil(v: f64) -> f64 {
    let p = 10f64.powf(v.max(1e-9).log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * p)
        .find(|&c| c >= v)
        .unwrap_or(10.0 * p)
}

fn put(img: &mut RgbaImage, x: i64, y: i64, c: [u8; 4]) {
    if x >= 0 && y >= 0 && x < i64::from(img.width()) && y < i64::from(img.height()) {
        img.put_pixel(x as u32, y as u32, image::Rgba(c));
    }
}

/// Axis-aligned lines only.
fn line(img: &mut RgbaImage, a: (i64, i64), b: (i64, i64), c: [u8; 4]) {
    for y in a.1.min(b.1)..=a.1.max(b.1) {
        for x in a.0.min(b.0)..=a.0.max(b.0) {
            put(img, x, y, c);
        }
    }
}

/// Text in a 3×5 pixel font drawn at twice its size (digits, `.`, `/`,
/// `-`, space and the capitals the plot uses; others draw as blanks).
fn text(img: &mut RgbaImage, x: i64, y: i64, s: &str, c: [u8; 4]) {
    for (n, ch) in s.chars().enumerate() {
        let rows: [u8; 5] = match ch {
            '0' | 'O' => [7, 5, 5, 5, 7],
            '1' => [2, 6, 2, 2, 7],
            '2' => [7, 1, 7, 4, 7],
            '3' => [7, 1, 7, 1, 7],
            '4' => [5, 5, 7, 1, 1],
            '5' | 'S' => [7, 4, 7, 1, 7],
            '6' => [7, 4, 7, 5, 7],
            '7' => [7, 1, 1, 1, 1],
            '8' => [7, 5, 7, 5, 7],
            '9' => [7, 5, 7, 1, 7],
            '.' => [0, 0, 0, 0, 2],
            '/' => [1, 1, 2, 4, 4],
            '-' => [0, 0, 7, 0, 0],
            'A' => [2, 5, 7, 5, 5],
            'C' => [7, 4, 4, 4, 7],
            'D' => [6, 5, 5, 5, 6],
            'E' => [7, 4, 7, 4, 7],
            'F' => [7, 4, 7, 4, 4],
            'I' => [7, 2, 2, 2, 7],
            'L' => [4, 4, 4, 4, 7],
            'M' => [5, 7, 7, 5, 5],
            'P' => [7, 5, 7, 4, 4],
            'R' => [6, 5, 6, 5, 5],
            'T' => [7, 2, 2, 2, 2],
            'U' => [5, 5, 5, 5, 7],
            'Y' => [5, 5, 2, 2, 2],
            _ => [0; 5],
        };
        let x0 = x + 8 * n as i64;
        for (ry, bits) in rows.iter().enumerate() {
            for rx in 0..3 {
                if bits & (4 >> rx) != 0 {
                    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        put(img, x0 + 2 * rx + dx, y + 2 * ry as i64 + dy, c);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_keeps_colours_and_camera_ids_and_skips_empty_texels() {
        // Left half camera 3 in red, right half camera 5 in blue, one empty column.
        let src = RgbaImage::from_fn(8, 8, |x, _| match x {
            0..=3 => image::Rgba([200, 0, 0, 3]),
            4 => image::Rgba([0, 0, 0, 0]),
            _ => image::Rgba([0, 0, 200, 5]),
        });
        let out = resample_layer(&src, 4, 3);
        assert_eq!(out.dimensions(), (4, 3));
        for y in 0..3 {
            assert_eq!(out.get_pixel(0, y).0, [200, 0, 0, 3]);
            assert_eq!(out.get_pixel(3, y).0, [0, 0, 200, 5]);
            // Straddles the empty column: only texels with data blend.
            let p = out.get_pixel(2, y).0;
            assert!(p[3] == 3 || p[3] == 5, "{p:?}");
            assert_eq!(p[1], 0);
        }
        let empty = resample_layer(&RgbaImage::new(8, 8), 3, 5);
        assert!(empty.pixels().all(|p| p.0 == [0, 0, 0, 0]));
    }

    #[test]
    fn plot_axes_round_up_and_dots_land_where_their_values_say() {
        assert_eq!(nice_ceil(26.0), 50.0);
        assert_eq!(nice_ceil(264.0 * 1.1), 500.0);
        assert_eq!(nice_ceil(1.0), 1.0);
        let points = vec![
            ("fast".to_string(), 25.0, 0.997, 0.984),
            ("accurate".to_string(), 250.0, 0.999, 0.984),
        ];
        let img = plot(&points);
        let red = |x: u32, y: u32| img.get_pixel(x, y).0 == [210, 40, 40, 255];
        // x: 0..500 over 70..620; y: 0.980..1 over 350..30.
        let (sx, sy) = (
            |x: f64| 70 + (x / 500.0 * 550.0) as u32,
            |y: f64| 350 - ((y - 0.98) / 0.02 * 320.0) as u32,
        );
        assert!(red(sx(25.0), sy(0.997)) && red(sx(250.0), sy(0.999)));
        assert!(!red(sx(250.0), sy(0.997)));
        // Some text was drawn: the axis title's grey pixels near the top left.
        assert!((8..60).any(|x| img.get_pixel(x, 10).0 == [120, 120, 120, 255]));
    }
}
