//! UI frame times while the studio saves a large project: 60 labelled
//! frames of 2048² texels, every one changed since the last save (the
//! worst case: every map is encoded again). The studio runs in
//! egui_kittest's harness (input, layout, the commands and the jobs'
//! reports of each frame; no GPU), stepping as fast as it can while the
//! save runs on its worker thread.
//!
//! Beside it, in the same run, the baseline: the same save called on the
//! calling thread, which is how long one UI frame took when the studio
//! saved on the UI thread; and a save of unchanged maps (digests only).
//!
//! `cargo bench -p fvv-app --bench studio_save` (add `-- --frames N
//! --size S` for other sizes). Prints one JSON object.

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use egui_kittest::Harness;

use fvv_app::studio::{AppCommand, Command, StudioApp};
use fvv_core::labels::LabelMap;
use fvv_core::project::{self, MaterialEntry, ProjectData, Settings, Slot, ViewState};
use fvv_core::rng::Rng;

/// A label map of `size`² with a few dozen random discs of materials 1..=4
/// over material 1, so PNG encoding costs what a painted map does.
fn painted(size: u32, seed: u64) -> LabelMap {
    let mut m = LabelMap::new(size, size);
    m.ids.fill(1);
    let mut r = Rng::new(seed);
    for _ in 0..40 {
        let (cx, cy) = (r.next_f32() * size as f32, r.next_f32() * size as f32);
        let rad = (0.02 + 0.08 * r.next_f32()) * size as f32;
        let id = 1 + r.below(4) as u8;
        let (x0, x1) = ((cx - rad).max(0.0) as u32, ((cx + rad) as u32).min(size));
        let (y0, y1) = ((cy - rad).max(0.0) as u32, ((cy + rad) as u32).min(size));
        for y in y0..y1 {
            for x in x0..x1 {
                let (dx, dy) = (x as f32 - cx, y as f32 - cy);
                if dx * dx + dy * dy <= rad * rad {
                    m.ids[(y * size + x) as usize] = id;
                }
            }
        }
    }
    m
}

fn project(scene: &Path, proj: &Path, frames: usize, size: u32) -> ProjectData {
    let materials = (1..=4)
        .map(|id| MaterialEntry {
            id,
            name: format!("m{id}"),
            colour: fvv_core::labels::palette_colour(id),
            visible: true,
            locked: false,
        })
        .collect();
    ProjectData {
        relight: Default::default(),
        scene: project::relative_scene_path(proj, scene),
        uv_size: size,
        materials,
        labels: (0..frames)
            .map(|f| (f, (Arc::new(painted(size, f as u64)), f == 0)))
            .collect(),
        confidence: Default::default(),
        settings: Settings::default(),
        view: ViewState::default(),
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn arg(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() {
    let frames = arg("--frames", 60);
    let size = arg("--size", 2048) as u32;
    let tmp = tempfile::tempdir().expect("temporary folder");
    let scene = tmp.path().join("scene");
    let sample = fvv_samples::SampleParams {
        frames,
        image_size: 64,
        uv_size: 64,
        ..Default::default()
    };
    fvv_samples::write_sample(&scene, &sample, &|_, _| {}).expect("sample");
    let proj = tmp.path().join("scene.fvvproj");
    let data = project(&scene, &proj, frames, size);

    // Baseline: the same save on the calling thread into an empty folder
    // (every map encoded), which is how long the UI froze when the studio
    // saved on its own thread.
    let base = tmp.path().join("baseline.fvvproj");
    let t = Instant::now();
    project::save(&base, &data, Slot::Main).expect("baseline save");
    let blocking_ms = t.elapsed().as_secs_f64() * 1e3;
    // The same data again: nothing changed, only digests and the JSON.
    let t = Instant::now();
    project::save(&base, &data, Slot::Main).expect("unchanged save");
    let unchanged_ms = t.elapsed().as_secs_f64() * 1e3;

    project::save(&proj, &data, Slot::Main).expect("project");
    let p = proj.clone();
    let mut h = Harness::builder()
        .with_size(egui::Vec2::new(1200.0, 800.0))
        .build_eframe(move |cc| StudioApp::new(cc, Some(&p)));
    // Stop the top-layer builder: its work would compete with the save for
    // the two cores and blur what is measured.
    h.state_mut().push(AppCommand::CancelLayers);
    h.run_steps(5);
    // Change every frame (erase a dab: every map starts with material 1
    // there), so the save has every map to encode again.
    for f in 0..frames {
        h.state_mut().push(Command::SetFrame(f));
        h.state_mut().push(Command::StrokeBegin(
            fvv_app::studio::Tool::Eraser,
            glam::Vec2::new(10.0, 10.0),
        ));
        h.state_mut().push(Command::StrokeEnd);
        h.step();
    }
    let mut idle = Vec::new();
    for _ in 0..30 {
        let t = Instant::now();
        h.step();
        idle.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let t0 = Instant::now();
    h.state_mut().push(AppCommand::Save);
    let mut during = Vec::new();
    loop {
        let t = Instant::now();
        h.step();
        during.push(t.elapsed().as_secs_f64() * 1e3);
        if !h.state().saving() || t0.elapsed() > Duration::from_secs(600) {
            break;
        }
    }
    let save_ms = t0.elapsed().as_secs_f64() * 1e3;
    let dirty = h.state().document().is_some_and(|d| d.is_dirty());
    let saved = project::load(&proj, Slot::Main).expect("saved project loads");
    assert_eq!(saved.labels.len(), frames, "every frame saved");
    // Every map was written again: the erased dab is on disk.
    let erased = saved
        .labels
        .values()
        .filter(|(m, _)| m.ids[(10 * size + 10) as usize] == 0)
        .count();
    assert_eq!(erased, frames, "every frame's edit saved");
    idle.sort_by(f64::total_cmp);
    during.sort_by(f64::total_cmp);
    let report = serde_json::json!({
        "bench": "studio_save",
        "frames": frames,
        "label_size": size,
        "threads": rayon::current_num_threads(),
        "saved_clean": !dirty,
        "frames_rewritten": erased,
        "save_ms": save_ms,
        "ui_frames_during_save": during.len(),
        "ui_frame_ms_during_save": {
            "p50": percentile(&during, 0.5),
            "p95": percentile(&during, 0.95),
            "max": during.last().copied().unwrap_or(f64::NAN),
        },
        "ui_frame_ms_idle": {
            "p50": percentile(&idle, 0.5),
            "max": idle.last().copied().unwrap_or(f64::NAN),
        },
        "baseline_blocking_save_ms": blocking_ms,
        "unchanged_save_ms": unchanged_ms,
    });
    println!(
        "{}",
        serde_json::to_string_pretty(&report).expect("serialisable")
    );
}
