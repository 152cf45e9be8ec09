//! One label-propagation step (carry, diffuse, fuse, cut) at three label
//! sizes, beside the same step on one thread. The sequence is two frames of
//! a textured two-material atlas whose boundary slides by a texel, so the
//! step does what it does between two frames of a capture: estimate the
//! motion, move the soft labels near the boundary, cut them. Throughput is
//! texels of the label grid.

use std::collections::BTreeMap;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use image::RgbaImage;

use fvv_core::flow::Preset;
use fvv_core::labels::LabelMap;
use fvv_core::progress::Progress;
use fvv_core::propagate::{PropagateParams, PropagateRequest, propagate};
use fvv_core::rng::Rng;
use fvv_core::sequence::UvGrid;

/// Frame `f` of a `w`² atlas: four charts parted by 4-texel gutters, two
/// materials split by a wavy boundary that moves one texel per frame, a
/// noisy texture that moves with it, and a lighting gain that changes.
fn frame(w: u32, f: usize) -> (RgbaImage, LabelMap) {
    let mut img = RgbaImage::new(w, w);
    let mut lab = LabelMap::new(w, w);
    let mut rng = Rng::new(7);
    let noise: Vec<f32> = (0..(w * w) as usize).map(|_| rng.next_f32()).collect();
    let half = w / 2;
    let gain = 0.85 + 0.1 * (f as f32 * 0.9).sin();
    for y in 0..w {
        for x in 0..w {
            let (cx, cy) = (x % half, y % half);
            if cx < 2 || cy < 2 || cx + 2 >= half || cy + 2 >= half {
                continue;
            }
            let shift = f as f32;
            let edge = half as f32 * 0.5 + 6.0 * (y as f32 * 0.05).sin() + shift;
            let right = cx as f32 + 0.5 > edge;
            let u = (x as f32 - shift).rem_euclid(w as f32) as u32;
            let tex = 0.6 + 0.4 * noise[(y * w + u) as usize];
            let base = if right {
                [0.25, 0.35, 0.8]
            } else {
                [0.8, 0.55, 0.3]
            };
            let c = base.map(|b| (b * tex * gain * 255.0) as u8);
            img.put_pixel(x, y, image::Rgba([c[0], c[1], c[2], 1]));
            lab.ids[(y * w + x) as usize] = if right { 2 } else { 1 };
        }
    }
    (img, lab)
}

fn step(c: &mut Criterion) {
    let mut g = c.benchmark_group("propagation_step");
    g.sample_size(10)
        .warm_up_time(std::time::Duration::from_millis(300))
        .measurement_time(std::time::Duration::from_secs(1));
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("thread pool");
    for w in [256u32, 512, 1024] {
        let (a, key) = frame(w, 0);
        let (b, _) = frame(w, 1);
        let grid = UvGrid {
            width: w,
            height: w,
            covered: a.pixels().map(|p| p.0[3] > 0).collect(),
            seams: Vec::new(),
            mesh: None,
        };
        let tops = vec![a, b];
        let keyframes = BTreeMap::from([(0, key)]);
        let params = PropagateParams::preset(Preset::Fast);
        let req = PropagateRequest {
            sequence: &tops,
            grid: &grid,
            range: 1..2,
            keyframes: &keyframes,
            params: &params,
            on_frame: None,
        };
        g.throughput(Throughput::Elements(u64::from(w) * u64::from(w)));
        g.bench_with_input(BenchmarkId::new("fast", w), &req, |bch, req| {
            bch.iter(|| propagate(req, &Progress::new()).expect("valid input"));
        });
        g.bench_with_input(BenchmarkId::new("fast_1thread", w), &req, |bch, req| {
            bch.iter(|| one.install(|| propagate(req, &Progress::new()).expect("valid input")));
        });
    }
    g.finish();
}

criterion_group!(benches, step);
criterion_main!(benches);
