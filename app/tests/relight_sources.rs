//! The studio's two relit-preview sources on the same inputs: the WGSL
//! pass (`GpuRelit`, on lavapipe in CI) against the CPU reference
//! (`CpuRelit`), through the sequence of edits the studio sends them, so
//! what each keeps between calls (the CPU's shading factors, the GPU's
//! uploads) is checked as well: after every edit both must still match,
//! and match a fresh source that derived everything anew.

use glam::Vec3;
use image::RgbaImage;

use fvv_app::studio::{CpuRelit, GpuRelit, InputIds, RelitSource};
use fvv_core::layers::UvAtlas;
use fvv_core::relight::{Light, Lighting, MaterialParams, RelightInput, SurfaceTexels};
use fvv_core::shading::{ShadowMap, ShadowParams};

const SIZE: u32 = 256;

fn device() -> (wgpu::Device, wgpu::Queue, String) {
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
        .expect("no graphics adapter: install Mesa's software drivers (Debian: mesa-vulkan-drivers libvulkan1)");
    let name = adapter.get_info().name;
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        required_limits:
            wgpu::Limits::downlevel_webgl2_defaults().using_resolution(adapter.limits()),
        ..Default::default()
    }))
    .expect("device");
    (device, queue, name)
}

/// One frame of the sample with its true labels and a patterned detail map.
struct Frame {
    surface: SurfaceTexels,
    labels: Vec<u8>,
    detail: Vec<Vec3>,
    positions: Vec<Vec3>,
    tris: Vec<[u32; 3]>,
}

fn frame() -> Frame {
    let figure = fvv_samples::Figure::new();
    let topo = figure.topology();
    let positions = figure.positions(0, 1);
    let atlas = UvAtlas::new(topo, SIZE, 2).expect("atlas");
    let surface = SurfaceTexels::new(&atlas, topo, &positions).expect("surface");
    let labels = fvv_samples::surface_truth(SIZE).labels.ids;
    let detail = (0..surface.len())
        .map(|i| {
            let (x, y) = ((i as u32 % SIZE) as f32, (i as u32 / SIZE) as f32);
            Vec3::new((x * 0.3).sin(), (y * 0.2).cos(), (x * 0.1 + y * 0.07).sin()) * 0.1
        })
        .collect();
    Frame {
        surface,
        labels,
        detail,
        positions,
        tris: topo.tris.clone(),
    }
}

fn materials(shine: f32) -> Vec<MaterialParams> {
    let mut m = vec![MaterialParams::default(); 256];
    for (id, kd) in [
        (1, Vec3::new(0.8, 0.6, 0.5)),
        (2, Vec3::new(0.1, 0.2, 0.6)),
        (3, Vec3::new(0.5, 0.5, 0.5)),
        (4, Vec3::new(0.9, 0.1, 0.1)),
        (5, Vec3::new(0.05, 0.05, 0.05)),
    ] {
        m[id] = MaterialParams {
            kd,
            is: shine * id as f32 / 5.0,
            rho: 1.0,
        };
    }
    m
}

fn lighting(dir: Vec3, strength: f32) -> Lighting {
    Lighting {
        ambient: 0.2,
        diffuse: 0.8,
        lights: vec![
            Light {
                direction: dir.normalize(),
                strength,
            },
            Light {
                direction: Vec3::new(-0.4, 0.8, 0.3).normalize(),
                strength: 0.5,
            },
        ],
    }
}

/// Mean and max absolute difference per channel over the surface, /255.
fn diff(a: &RgbaImage, b: &RgbaImage) -> (f64, u8) {
    let (mut sum, mut n, mut max) = (0u64, 0u64, 0u8);
    for (p, q) in a.pixels().zip(b.pixels()) {
        assert_eq!(p.0[3], q.0[3], "coverage differs");
        if p.0[3] == 0 {
            continue;
        }
        for c in 0..3 {
            let d = p.0[c].abs_diff(q.0[c]);
            sum += u64::from(d);
            max = max.max(d);
            n += 1;
        }
    }
    assert!(n > 3 * 5000, "{n} surface channels");
    (sum as f64 / n as f64, max)
}

/// One edit: the inputs after it, and the versions the studio gives them.
struct Step {
    what: &'static str,
    materials: Vec<MaterialParams>,
    lighting: Lighting,
    shadows: u64,
    detail: u64,
    eye: Vec3,
}

#[test]
fn the_gpu_source_matches_the_cpu_reference_through_a_session_of_edits() {
    let (device, queue, name) = device();
    let f = frame();
    let mut gpu = GpuRelit::new(device.clone(), queue.clone(), name);
    let mut cpu = CpuRelit::default();
    let eye = Vec3::new(0.3, 1.2, 3.0);
    let shadows_of = |l: &Lighting| -> Vec<ShadowMap> {
        l.lights
            .iter()
            .map(|l| ShadowMap::new(&f.positions, &f.tris, l.direction, ShadowParams::default()))
            .collect()
    };
    let capture = Vec3::new(0.5, 0.7, 0.6);
    let moved = Vec3::new(-0.6, 0.5, 0.5);
    let step = |what, shine, light: Lighting, shadows, detail, eye| Step {
        what,
        materials: materials(shine),
        lighting: light,
        shadows,
        detail,
        eye,
    };
    let steps = [
        step("first", 0.2, lighting(capture, 1.0), 1, 1, eye),
        step("k_d/i_s slider", 0.5, lighting(capture, 1.0), 1, 1, eye),
        step("light strength", 0.5, lighting(capture, 0.6), 1, 1, eye),
        step("light moved", 0.5, lighting(moved, 0.6), 2, 1, eye),
        step(
            "orbit",
            0.5,
            lighting(moved, 0.6),
            2,
            1,
            Vec3::new(-2.0, 1.0, 2.0),
        ),
        step("new detail map", 0.0, lighting(moved, 0.6), 2, 2, eye),
    ];
    let mut previous: Option<RgbaImage> = None;
    for Step {
        what,
        materials: m,
        lighting: l,
        shadows: shadows_id,
        detail: detail_id,
        eye,
    } in steps
    {
        let shadows = shadows_of(&l);
        let detail: Vec<Vec3> = if detail_id == 1 {
            f.detail.clone()
        } else {
            f.detail.iter().map(|d| -*d * 2.0).collect()
        };
        let input = RelightInput {
            surface: &f.surface,
            labels: &f.labels,
            detail: &detail,
            materials: &m,
            lighting: &l,
            shadows: &shadows,
            eye,
        };
        let ids = InputIds {
            surface: 1,
            detail: detail_id,
            shadows: shadows_id,
        };
        let g = gpu.relit(&input, ids).expect("gpu");
        let c = cpu.relit(&input, ids).expect("cpu");
        let (mean, max) = diff(&g, &c);
        eprintln!("{what}: GPU vs CPU mean {mean:.4}/255, max {max}/255");
        assert!(mean <= 1.0 && max <= 4, "{what}: mean {mean}, max {max}");
        // What each kept must not leave anything stale.
        let fresh_gpu = GpuRelit::new(device.clone(), queue.clone(), String::new())
            .relit(&input, ids)
            .expect("fresh gpu");
        assert_eq!(g.as_raw(), fresh_gpu.as_raw(), "{what}: GPU uploads stale");
        let fresh_cpu = CpuRelit::default().relit(&input, ids).expect("fresh cpu");
        assert_eq!(c.as_raw(), fresh_cpu.as_raw(), "{what}: CPU factors stale");
        if let Some(p) = &previous {
            assert_ne!(p.as_raw(), c.as_raw(), "{what} changed nothing");
        }
        previous = Some(c);
    }
}
