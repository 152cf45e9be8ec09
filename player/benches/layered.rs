//! The GPU layered pass (Eq. 1 per fragment) drawing an 800×600 view of
//! the built-in sample from λ = 4 layers at 1024², on each adapter here
//! (lavapipe on Vulkan, llvmpipe on GL on a machine without a GPU): one
//! frame is the view uniform, the draw and the wait for the GPU, as a
//! player's frame is without presenting. Before criterion's numbers it
//! prints the frame-time distribution of 120 frames (fps, median, p90,
//! p99), and the CPU reference's time for the same view as the baseline.

#![allow(
    missing_docs,
    reason = "criterion's macros generate undocumented items"
)]

#[path = "../tests/support/mod.rs"]
mod support;

use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use glam::Vec3;

use fvv_core::camera::Camera;
use fvv_core::render::{RenderParams, render};
use fvv_core::sequence::{Sequence, SequenceParams};
use fvv_player::{LAYERED_TARGET_FORMAT, LayeredPass};

const UV: u32 = 1024;
const LAYERS: usize = 4;

fn layered(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("tempdir");
    let params = fvv_samples::SampleParams {
        frames: 1,
        image_size: 512,
        uv_size: UV,
        ..Default::default()
    };
    fvv_samples::write_sample(dir.path(), &params, &|_, _| {}).expect("sample");
    let seq = Sequence::open(dir.path(), SequenceParams::default()).expect("sequence");
    let scene = seq.scene();
    let stack = seq.layer_stack(0, UV, LAYERS).expect("layers");
    let positions = seq.positions(0).expect("positions");
    let cameras = seq.cameras().to_vec();
    let viewer = Camera::look_at(
        "viewer",
        800,
        600,
        40f32.to_radians(),
        Vec3::new(1.2, 1.4, 3.0),
        Vec3::new(0.0, 0.95, 0.0),
    )
    .expect("camera");
    let rp = RenderParams::default();
    let t = Instant::now();
    let cpu = render(&viewer, &scene.topology, &positions, &stack, &cameras, &rp).expect("cpu");
    let cpu_ms = t.elapsed().as_secs_f64() * 1e3;
    let covered = cpu.data.iter().filter(|p| p.w > 0.0).count();
    eprintln!("CPU reference: {cpu_ms:.1} ms for the 800x600 view ({covered} px covered)");

    let mut g = c.benchmark_group("layered_800x600");
    g.sample_size(20)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    for (device, queue, adapter) in support::devices() {
        let mut pass = LayeredPass::new(&device, UV).expect("pass");
        pass.set_layers(&queue, &stack).expect("layers");
        pass.set_mesh(&queue, &scene.topology, &positions)
            .expect("mesh");
        let target = device.create_texture(&wgpu::TextureDescriptor {
            label: None,
            size: wgpu::Extent3d {
                width: 800,
                height: 600,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: LAYERED_TARGET_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
            view_formats: &[],
        });
        let view = target.create_view(&wgpu::TextureViewDescriptor::default());
        let frame = |pass: &mut LayeredPass| {
            let mut enc =
                device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
            pass.encode(&queue, &mut enc, &viewer, &cameras, &rp, &view)
                .expect("encode");
            queue.submit([enc.finish()]);
            device
                .poll(wgpu::PollType::wait_indefinitely())
                .expect("poll");
        };
        frame(&mut pass);
        let mut ms: Vec<f64> = (0..120)
            .map(|_| {
                let t = Instant::now();
                frame(&mut pass);
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        ms.sort_by(f64::total_cmp);
        let mean = ms.iter().sum::<f64>() / ms.len() as f64;
        let at = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
        eprintln!(
            "{adapter}: {:.1} fps; frame ms median {:.2}, p90 {:.2}, p99 {:.2}, max {:.2}; CPU reference / GPU frame {:.1}x",
            1e3 / mean,
            at(0.5),
            at(0.9),
            at(0.99),
            at(1.0),
            cpu_ms / at(0.5)
        );
        let name = if adapter.contains("(Gl)") {
            "gl"
        } else {
            "vulkan"
        };
        g.bench_function(name, |b| b.iter(|| frame(&mut pass)));
    }
    g.finish();
}

criterion_group!(benches, layered);
criterion_main!(benches);
