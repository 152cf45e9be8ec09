//! Criterion benchmarks of the hot paths on the built-in sample: layer
//! building, rendering and camera rasterisation, each with a baseline in
//! the same run (one thread; the best-camera render path).

#![allow(
    missing_docs,
    reason = "criterion's macros generate undocumented items"
)]

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use glam::Vec3;

use fvv_core::blend::BlendRule;
use fvv_core::camera::Camera;
use fvv_core::raster::rasterize_camera;
use fvv_core::render::{BlendMode, RenderParams, ViewGeometry, render_view};
use fvv_core::sequence::{Sequence, SequenceParams};
use fvv_core::texture::LinearImage;

struct Frame {
    seq: Sequence,
    positions: Vec<Vec3>,
    cams: Vec<Camera>,
    images: Vec<LinearImage>,
    _dir: tempfile::TempDir,
}

fn frame() -> Frame {
    let dir = tempfile::tempdir().expect("tempdir");
    let params = fvv_samples::SampleParams {
        frames: 1,
        image_size: 512,
        uv_size: 256,
        ..Default::default()
    };
    fvv_samples::write_sample(dir.path(), &params, &|_, _| {}).expect("sample");
    let seq = Sequence::open(dir.path(), SequenceParams::default()).expect("scene");
    let positions = seq.positions(0).expect("mesh");
    let images = seq.capture_images(0).expect("images");
    let cams = seq.cameras().to_vec();
    Frame {
        seq,
        positions,
        cams,
        images,
        _dir: dir,
    }
}

fn layers(c: &mut Criterion) {
    let f = frame();
    let layers = f.seq.params().layer.layers;
    let mut g = c.benchmark_group("layers");
    g.sample_size(10);
    let single = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    for size in [512u32, 1024] {
        let atlas = f.seq.atlas(size).expect("atlas");
        let build = || {
            f.seq
                .build_stack_from(size, layers, &f.positions, &f.images)
                .expect("layers")
        };
        g.throughput(Throughput::Elements(atlas.covered.len() as u64));
        g.bench_with_input(BenchmarkId::new("8x512", size), &size, |b, _| b.iter(build));
        g.bench_with_input(BenchmarkId::new("8x512_1thread", size), &size, |b, _| {
            b.iter(|| single.install(build))
        });
    }
    g.finish();
}

fn render(c: &mut Criterion) {
    let f = frame();
    let topo = &f.seq.scene().topology;
    let stack = f
        .seq
        .build_stack_from(1024, 4, &f.positions, &f.images)
        .expect("layers");
    let cam = Camera::look_at(
        "bench",
        800,
        600,
        40f32.to_radians(),
        Vec3::new(2.2, 1.6, 2.4),
        Vec3::new(0.0, 0.95, 0.0),
    )
    .expect("camera");
    let geom = ViewGeometry::new(&cam, topo, &f.positions).expect("geometry");
    let mut g = c.benchmark_group("render_800x600");
    g.throughput(Throughput::Elements(geom.pixels.len() as u64));
    g.bench_function("rasterise", |b| {
        b.iter(|| ViewGeometry::new(&cam, topo, &f.positions).expect("geometry"))
    });
    g.bench_function("rasterise_3x3", |b| {
        b.iter(|| ViewGeometry::with_samples(&cam, topo, &f.positions, 3).expect("geometry"))
    });
    let geom3 = ViewGeometry::with_samples(&cam, topo, &f.positions, 3).expect("geometry");
    g.bench_function("natural_3x3", |b| {
        b.iter(|| render_view(&geom3, &stack, &f.cams, &RenderParams::default()).expect("render"))
    });
    for (name, mode, blend) in [
        ("blend_k3", BlendMode::Blend, BlendRule::default()),
        ("paper_k3", BlendMode::Blend, BlendRule::Paper),
        ("natural", BlendMode::Blend, BlendRule::Natural),
        ("best_camera", BlendMode::BestCamera, BlendRule::default()),
    ] {
        let p = RenderParams {
            mode,
            blend,
            ..Default::default()
        };
        g.bench_function(name, |b| {
            b.iter(|| render_view(&geom, &stack, &f.cams, &p).expect("render"))
        });
    }
    g.finish();
}

fn raster(c: &mut Criterion) {
    let f = frame();
    let mut g = c.benchmark_group("rasterize_camera");
    let tris = &f.seq.scene().topology.tris;
    g.throughput(Throughput::Elements(tris.len() as u64));
    g.bench_function("512x512", |b| {
        b.iter(|| rasterize_camera(&f.cams[0], &f.positions, tris))
    });
    g.finish();
}

criterion_group!(benches, layers, render, raster);
criterion_main!(benches);
