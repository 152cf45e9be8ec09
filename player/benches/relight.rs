//! The GPU relighting pass at 1024² on whatever adapter exists (lavapipe
//! on a machine without a GPU), beside the CPU reference it replaces.
//!
//! The studio's budget: a slider change (a material or a light strength)
//! re-renders the preview within 16 ms. That path sends the material table
//! and the lighting uniforms (a few KiB), draws and waits. A change of light
//! direction also rebuilds the shadow maps on the CPU and re-sends them.

#![allow(
    missing_docs,
    reason = "criterion's macros generate undocumented items"
)]

#[path = "../tests/support/mod.rs"]
mod support;

use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};

use fvv_core::relight::relight_texels;
use fvv_player::RelightPass;

const SIZE: u32 = 1024;

fn relight(c: &mut Criterion) {
    let (device, queue) = support::device();
    let mut input = support::figure_input(SIZE);
    let mut pass = RelightPass::new(&device, SIZE).expect("pass");
    support::upload(&mut pass, &queue, &input);
    let target = pass.create_target();
    let draw = |pass: &RelightPass, eye| {
        let mut enc =
            device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        pass.encode(&queue, &mut enc, eye, &target.view)
            .expect("encode");
        queue.submit([enc.finish()]);
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .expect("poll");
    };

    let mut g = c.benchmark_group("relight_1024");
    g.throughput(Throughput::Elements(u64::from(SIZE * SIZE)));
    g.bench_function("gpu_slider_change", |b| {
        let mut k = 0u32;
        b.iter(|| {
            k += 1;
            input.materials[2].is = 0.1 + 0.01 * (k % 10) as f32;
            input.lighting.lights[0].strength = 0.8 + 0.02 * (k % 10) as f32;
            pass.set_materials(&queue, &input.materials);
            pass.update_lights(&queue, &input.lighting).expect("lights");
            draw(&pass, input.eye);
        });
    });
    g.bench_function("gpu_slider_change_read_back", |b| {
        b.iter(|| {
            pass.set_materials(&queue, &input.materials);
            pass.update_lights(&queue, &input.lighting).expect("lights");
            draw(&pass, input.eye);
            target.read_rgba8(&device, &queue).expect("read back")
        });
    });
    g.bench_function("gpu_light_direction_change_upload", |b| {
        b.iter(|| {
            pass.set_lighting(&queue, &input.lighting, &input.shadows)
                .expect("lighting");
            draw(&pass, input.eye);
        });
    });
    g.bench_function("cpu_shadow_maps_rebuild_3x1024", |b| {
        b.iter(|| support::shadow_maps(&input.positions, &input.tris, &input.lighting));
    });
    g.bench_function("cpu_relight_texels", |b| {
        b.iter(|| relight_texels(&input.as_relight()).expect("relight"));
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(4));
    targets = relight
}
criterion_main!(benches);
