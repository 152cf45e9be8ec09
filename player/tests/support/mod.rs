//! Shared by the GPU relighting tests and benchmark: a headless device and
//! the built-in sample's figure set up to exercise every branch of Eq. 2.

#![allow(
    dead_code,
    reason = "the tests and the benchmark each use part of this module"
)]

use glam::Vec3;

use fvv_core::color::encode_u8;
use fvv_core::layers::UvAtlas;
use fvv_core::relight::{
    KIND_EMPTY, KIND_OPEN, Light, Lighting, MaterialParams, RelightInput, SurfaceTexels,
    relight_texels,
};
use fvv_core::rng::Rng;
use fvv_core::shading::{ShadowMap, ShadowParams};
use fvv_player::RelightPass;

/// A headless device under the limits a phone-class GL device offers.
pub fn device() -> (wgpu::Device, wgpu::Queue) {
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
        .expect("no graphics adapter: install Mesa's software drivers (Debian: mesa-vulkan-drivers libvulkan1)");
    let info = adapter.get_info();
    eprintln!("adapter: {} ({:?})", info.name, info.backend);
    pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        required_limits:
            wgpu::Limits::downlevel_webgl2_defaults().using_resolution(adapter.limits()),
        ..Default::default()
    }))
    .expect("device")
}

/// A headless device per backend that has an adapter here, Vulkan and GL
/// (Mesa's lavapipe and llvmpipe), under the same limits and with the
/// texture-compression features the adapter has; the name says which. At least one, or the test cannot run.
pub fn devices() -> Vec<(wgpu::Device, wgpu::Queue, String)> {
    adapters_and_devices()
        .into_iter()
        .map(|(_, d, q, name)| (d, q, name))
        .collect()
}

/// [`devices`] with the adapter each came from (for its format features).
pub fn adapters_and_devices() -> Vec<(wgpu::Adapter, wgpu::Device, wgpu::Queue, String)> {
    let mut out = Vec::new();
    for backends in [wgpu::Backends::VULKAN, wgpu::Backends::GL] {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        desc.backends = backends;
        let instance = wgpu::Instance::new(desc);
        let Ok(adapter) =
            pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
        else {
            eprintln!("no {backends:?} adapter here");
            continue;
        };
        let info = adapter.get_info();
        let Ok((device, queue)) =
            pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
                required_limits:
                    wgpu::Limits::downlevel_webgl2_defaults().using_resolution(adapter.limits()),
                // What the package player can sample natively.
                required_features: fvv_player::formats::compression_features(adapter.features()),
                ..Default::default()
            }))
        else {
            eprintln!(
                "{} ({:?}) gives no device under the WebGL2 limits",
                info.name, info.backend
            );
            continue;
        };
        out.push((
            adapter,
            device,
            queue,
            format!("{} ({:?})", info.name, info.backend),
        ));
    }
    assert!(
        !out.is_empty(),
        "no graphics adapter: install Mesa's software drivers (Debian: mesa-vulkan-drivers libvulkan1, libegl1 libgl1-mesa-dri)"
    );
    out
}

/// Everything one relighting needs, owned.
pub struct Input {
    pub surface: SurfaceTexels,
    pub labels: Vec<u8>,
    pub detail: Vec<Vec3>,
    pub materials: Vec<MaterialParams>,
    pub lighting: Lighting,
    pub shadows: Vec<ShadowMap>,
    pub eye: Vec3,
    /// Mesh the shadow maps are built from.
    pub positions: Vec<Vec3>,
    pub tris: Vec<[u32; 3]>,
}

impl Input {
    pub fn as_relight(&self) -> RelightInput<'_> {
        RelightInput {
            surface: &self.surface,
            labels: &self.labels,
            detail: &self.detail,
            materials: &self.materials,
            lighting: &self.lighting,
            shadows: &self.shadows,
            eye: self.eye,
        }
    }
}

/// Three lights (strengths 1, 0.7, 0.5) on the figure, which shadows itself.
pub fn lighting() -> Lighting {
    Lighting {
        ambient: 0.2,
        diffuse: 0.8,
        lights: vec![
            Light {
                direction: fvv_samples::capture_light(),
                strength: 1.0,
            },
            Light {
                direction: fvv_samples::novel_light(),
                strength: 0.7,
            },
            Light {
                direction: Vec3::new(0.1, 0.95, -0.3).normalize(),
                strength: 0.5,
            },
        ],
    }
}

/// One shadow map per light, at the default resolution (1024).
pub fn shadow_maps(positions: &[Vec3], tris: &[[u32; 3]], lighting: &Lighting) -> Vec<ShadowMap> {
    lighting
        .lights
        .iter()
        .map(|l| ShadowMap::new(positions, tris, l.direction, ShadowParams::default()))
        .collect()
}

/// Five materials for the sample's labels 0..=4 (label 5 falls back to
/// entry 0): grey, black with a highlight, saturated red, white without
/// specular (i_s = 0), green without detail (ρ = 0).
pub fn materials() -> Vec<MaterialParams> {
    vec![
        MaterialParams {
            kd: Vec3::splat(0.5),
            is: 0.2,
            rho: 1.0,
        },
        MaterialParams {
            kd: Vec3::ZERO,
            is: 0.35,
            rho: 0.8,
        },
        MaterialParams {
            kd: Vec3::new(1.0, 0.0, 0.0),
            is: 0.15,
            rho: 1.0,
        },
        MaterialParams {
            kd: Vec3::ONE,
            is: 0.0,
            rho: 1.0,
        },
        MaterialParams {
            kd: Vec3::new(0.3, 0.6, 0.2),
            is: 0.25,
            rho: 0.0,
        },
    ]
}

/// The sample's figure on a `size`² atlas with its true labels, a noisy
/// detail map with strongly negative and large texels, zero normals on
/// every 41st surface texel and label 3 made an open sheet.
pub fn figure_input(size: u32) -> Input {
    let figure = fvv_samples::Figure::new();
    let topo = figure.topology();
    let positions = figure.positions(0, 1);
    let atlas = UvAtlas::new(topo, size, 2).expect("atlas");
    let mut surface = SurfaceTexels::new(&atlas, topo, &positions).expect("surface");
    let labels = fvv_samples::surface_truth(size).labels.ids;
    let mut rng = Rng::new(11);
    let mut detail = Vec::with_capacity(surface.len());
    for i in 0..surface.len() {
        let noise = Vec3::new(rng.gauss(), rng.gauss(), rng.gauss()) * 0.08;
        detail.push(match i % 181 {
            0 | 53 => Vec3::splat(-3.0),
            59 | 120 => Vec3::splat(6.0),
            61 => Vec3::new(-1.5, 2.0, 0.3),
            _ => noise,
        });
    }
    let mut surfaced = 0usize;
    for ((kind, normal), &label) in surface
        .kind
        .iter_mut()
        .zip(&mut surface.normal)
        .zip(&labels)
    {
        if *kind == KIND_EMPTY {
            continue;
        }
        surfaced += 1;
        if surfaced.is_multiple_of(41) {
            *normal = Vec3::ZERO;
        }
        if label == 3 {
            *kind = KIND_OPEN;
        }
    }
    let lighting = lighting();
    let shadows = shadow_maps(&positions, &topo.tris, &lighting);
    Input {
        surface,
        labels,
        detail,
        materials: materials(),
        lighting,
        shadows,
        eye: Vec3::new(1.5, 1.6, 2.8),
        positions,
        tris: topo.tris.clone(),
    }
}

/// Uploads everything, relights once and reads the result back.
pub fn render_gpu(device: &wgpu::Device, queue: &wgpu::Queue, input: &Input) -> Vec<u8> {
    let mut pass = RelightPass::new(device, input.surface.size).expect("pass");
    upload(&mut pass, queue, input);
    let target = pass.create_target();
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
    pass.encode(queue, &mut enc, input.eye, &target.view)
        .expect("encode");
    queue.submit([enc.finish()]);
    target.read_rgba8(device, queue).expect("read back")
}

pub fn upload(pass: &mut RelightPass, queue: &wgpu::Queue, input: &Input) {
    pass.set_surface(queue, &input.surface).expect("surface");
    pass.set_labels(queue, &input.labels).expect("labels");
    pass.set_detail(queue, &input.detail).expect("detail");
    pass.set_materials(queue, &input.materials);
    pass.set_lighting(queue, &input.lighting, &input.shadows)
        .expect("lighting");
}

/// The CPU reference, linear RGB per texel.
pub fn render_cpu(input: &Input) -> Vec<Option<Vec3>> {
    relight_texels(&input.as_relight()).expect("relight")
}

/// Per-channel differences in 8-bit sRGB codes over the surface texels.
#[derive(Debug, Clone, Copy)]
pub struct Diff {
    /// Mean absolute difference, in units of 1/255.
    pub mean: f64,
    /// Largest absolute difference, in codes.
    pub max: u8,
    /// Surface texels compared.
    pub texels: usize,
    /// Surface texels whose alpha is not 255.
    pub not_opaque: usize,
}

pub fn compare(gpu: &[u8], cpu: &[Option<Vec3>]) -> Diff {
    let mut sum = 0u64;
    let mut max = 0u8;
    let mut texels = 0usize;
    let mut not_opaque = 0usize;
    for (g, c) in gpu.chunks_exact(4).zip(cpu) {
        let Some(c) = c else { continue };
        texels += 1;
        if g[3] != 255 {
            not_opaque += 1;
        }
        for (k, &v) in c.to_array().iter().enumerate() {
            let d = g[k].abs_diff(encode_u8(v));
            sum += u64::from(d);
            max = max.max(d);
        }
    }
    Diff {
        mean: sum as f64 / (3 * texels.max(1)) as f64,
        max,
        texels,
        not_opaque,
    }
}

/// A layered view read back from the GPU (RGBA8 sRGB) against the CPU
/// reference: mean and max difference in /255 over pixels both cover,
/// coverage IoU, and the pixels both cover.
pub fn compare_view(gpu: &[u8], cpu: &fvv_core::texture::LinearImage) -> (f64, u8, f64, usize) {
    let (mut both, mut either, mut sum, mut max) = (0usize, 0usize, 0u64, 0u8);
    for (i, px) in cpu.data.iter().enumerate() {
        let g = &gpu[4 * i..4 * i + 4];
        let (gc, cc) = (g[3] > 0, px.w > 0.0);
        either += usize::from(gc || cc);
        if gc && cc {
            both += 1;
            for k in 0..3 {
                let d = g[k].abs_diff(encode_u8(px[k]));
                sum += u64::from(d);
                max = max.max(d);
            }
        }
    }
    (
        sum as f64 / (3 * both.max(1)) as f64,
        max,
        both as f64 / either.max(1) as f64,
        both,
    )
}
