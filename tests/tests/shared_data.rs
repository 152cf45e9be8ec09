//! The pipeline on the path-traced sequences under `../shared/data/`, when
//! present: the scene reader accepts them and the renders reach a quality
//! floor. The reported numbers come from `fvv eval`; these bounds only
//! catch regressions.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use fvv_core::eval::{EvalParams, evaluate};
use fvv_core::scene::Scene;

fn data(name: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data")
        .join(name);
    p.join("scene.json").exists().then_some(p)
}

fn check(name: &str, capture_floor: f64, heldout_floor: f64) {
    let Some(dir) = data(name) else {
        eprintln!("skipping: ../shared/data/{name} is not present");
        return;
    };
    let scene = Scene::open(&dir).expect("scene opens");
    let params = EvalParams {
        uv_size: 512,
        frame_step: 8,
        max_frames: Some(2),
        ..Default::default()
    };
    let r = evaluate(&scene, &params, &|_, _| {}, &AtomicBool::new(false)).expect("eval");
    let cap = r.chosen.capture.as_ref().expect("capture views").psnr_avg;
    let held = r.chosen.heldout.as_ref().expect("held-out views").psnr_avg;
    eprintln!(
        "{name}: capture {cap:.2} dB, held-out {held:.2} dB, λ {}",
        r.layers
    );
    for row in &r.per_layers {
        eprintln!(
            "  λ {}: {:?} {:?}",
            row.layers,
            row.scores.capture.as_ref().map(|g| g.psnr_avg),
            row.scores.heldout.as_ref().map(|g| g.psnr_avg)
        );
    }
    eprintln!(
        "  best: {:?} {:?}",
        r.best_camera.capture.as_ref().map(|g| g.psnr_avg),
        r.best_camera.heldout.as_ref().map(|g| g.psnr_avg)
    );
    assert!(cap > capture_floor, "{name} capture {cap}");
    assert!(held > heldout_floor, "{name} held-out {held}");
}

#[test]
fn faerie_renders_above_floor() {
    check("faerie", 20.0, 20.0);
}

#[test]
fn faerie_proxy_renders_above_floor() {
    check("faerie-proxy", 15.0, 15.0);
}
