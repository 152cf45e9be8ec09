//! The pipeline on the path-traced sequences under `../shared/data/`, when
//! present: the scene reader accepts them and the renders reach a quality
//! floor (about 2 dB under what was measured on frames 0 and 8 at UV
//! 512²). The reported numbers come from `fvv eval`; these bounds only
//! catch regressions.

use fvv_core::eval::{EvalParams, evaluate};
use fvv_core::progress::Progress;
use fvv_core::sequence::{Sequence, SequenceParams};
use std::path::PathBuf;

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
    let seq = Sequence::open(&dir, SequenceParams::default()).expect("scene opens");
    let params = EvalParams {
        uv_size: 512,
        frame_step: 8,
        max_frames: Some(2),
        ..Default::default()
    };
    let r = evaluate(&seq, &params, &Progress::new()).expect("eval");
    let cap = r.chosen.capture.as_ref().expect("capture views").psnr_avg;
    let held = r.chosen.heldout.as_ref().expect("held-out views").psnr_avg;
    eprintln!(
        "{name}: capture {cap:.2} dB, held-out {held:.2} dB, λ {}",
        r.layers
    );
    // More layers must not hurt the capture views (each adds a camera's own data).
    let table: Vec<f64> = r
        .per_layers
        .iter()
        .filter_map(|l| l.scores.capture.as_ref().map(|g| g.psnr_avg))
        .collect();
    assert!(
        table.windows(2).all(|w| w[1] >= w[0] - 0.05),
        "{name}: {table:?}"
    );
    assert!(cap > capture_floor, "{name} capture {cap}");
    assert!(held > heldout_floor, "{name} held-out {held}");
}

#[test]
fn faerie_renders_above_floor() {
    check("faerie", 26.0, 23.0);
}

#[test]
fn faerie_proxy_renders_above_floor() {
    check("faerie-proxy", 20.0, 18.5);
}
