//! A brush stroke on a 2048² label map, as the studio applies it: the
//! stroke's dabs, then the overlay recomposed over the changed rectangle.
//! The studio redraws at 60 Hz, so one pointer move must fit in ~16 ms.
//! Baseline beside it: recomposing the whole overlay.

#![allow(
    missing_docs,
    reason = "criterion's macros generate undocumented items"
)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use glam::Vec2;
use image::RgbaImage;

use fvv_core::labels::LabelMap;
use fvv_core::paint::{BrushMode, BrushParams, Rect, Stroke, compose_overlay};

const SIZE: u32 = 2048;

fn guide() -> RgbaImage {
    RgbaImage::from_fn(SIZE, SIZE, |x, y| {
        image::Rgba([(x % 256) as u8, (y % 256) as u8, ((x ^ y) % 256) as u8, 255])
    })
}

fn stroke(c: &mut Criterion) {
    let guide = guide();
    let locks = [false; 256];
    let mut colours = [[0u8; 3]; 256];
    colours[3] = [200, 40, 40];
    let visible = [true; 256];
    let mut g = c.benchmark_group("brush_2048");
    for radius in [8.0f32, 32.0] {
        let params = BrushParams {
            radius,
            ..BrushParams::default()
        };
        // One pointer move: a 24-texel segment of a stroke, then its redraw.
        g.throughput(Throughput::Elements(1));
        g.bench_function(format!("move_r{radius}"), |b| {
            let mut map = LabelMap::new(SIZE, SIZE);
            let mut overlay = RgbaImage::new(SIZE, SIZE);
            let mut x = 100.0f32;
            let mut s = Stroke::begin(&map, 3, params, BrushMode::Paint).expect("stroke");
            b.iter(|| {
                let from = Vec2::new(x, 1000.0);
                x = if x > 1900.0 { 100.0 } else { x + 24.0 };
                let mut r = s
                    .add_point(&mut map, &locks, Some(&guide), from)
                    .expect("dab");
                r = r.union(
                    s.add_point(&mut map, &locks, Some(&guide), Vec2::new(x, 1000.0))
                        .expect("dab"),
                );
                compose_overlay(&mut overlay, &guide, &map, &colours, &visible, 0.5, r)
                    .expect("overlay");
            });
        });
    }
    g.bench_function("whole_overlay", |b| {
        let map = LabelMap::new(SIZE, SIZE);
        let mut overlay = RgbaImage::new(SIZE, SIZE);
        let all = Rect {
            x0: 0,
            y0: 0,
            x1: SIZE,
            y1: SIZE,
        };
        b.iter(|| {
            compose_overlay(&mut overlay, &guide, &map, &colours, &visible, 0.5, all)
                .expect("overlay")
        });
    });
    g.bench_function("stroke_finish_undo_record", |b| {
        let map0 = LabelMap::new(SIZE, SIZE);
        b.iter(|| {
            let mut map = map0.clone();
            let mut s =
                Stroke::begin(&map, 3, BrushParams::default(), BrushMode::Paint).expect("stroke");
            for k in 0..20 {
                s.add_point(
                    &mut map,
                    &locks,
                    None,
                    Vec2::new(500.0 + 10.0 * k as f32, 700.0),
                )
                .expect("dab");
            }
            s.finish(&map)
        });
    });
    g.finish();
}

criterion_group!(benches, stroke);
criterion_main!(benches);
