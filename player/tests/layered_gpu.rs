//! The GPU layered pass (`shaders/layered.wgsl`, Eq. 1 per fragment)
//! against the CPU reference `fvv_core::render::render`, pixel for pixel in
//! 8-bit sRGB, on the built-in sample's held-out cameras. Needs a Vulkan
//! or GL driver; CI installs Mesa's lavapipe (Debian package
//! mesa-vulkan-drivers).

mod support;

use fvv_core::color::encode_u8;
use fvv_core::render::{BlendMode, RenderParams, render};
use fvv_core::sequence::{Sequence, SequenceParams};
use fvv_player::{LAYERED_TARGET_FORMAT, LayeredPass, LayeredPassError, relight};

/// Renders `cam` on the GPU and returns RGBA8 sRGB bytes.
fn gpu_view(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    pass: &mut LayeredPass,
    cam: &fvv_core::camera::Camera,
    cameras: &[fvv_core::camera::Camera],
    params: &RenderParams,
) -> Vec<u8> {
    let target = device.create_texture(&wgpu::TextureDescriptor {
        label: None,
        size: wgpu::Extent3d {
            width: cam.width,
            height: cam.height,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: LAYERED_TARGET_FORMAT,
        usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
        view_formats: &[],
    });
    let view = target.create_view(&wgpu::TextureViewDescriptor::default());
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
    pass.encode(queue, &mut enc, cam, cameras, params, &view)
        .expect("encode");
    queue.submit([enc.finish()]);
    relight::read_rgba8(device, queue, &target).expect("read back")
}

#[test]
fn the_gpu_layered_render_matches_the_cpu_reference() {
    let dir = tempfile::tempdir().expect("tempdir");
    let params = fvv_samples::SampleParams {
        frames: 1,
        image_size: 160,
        uv_size: 256,
        ..Default::default()
    };
    fvv_samples::write_sample(dir.path(), &params, &|_, _| {}).expect("sample");
    let seq = Sequence::open(dir.path(), SequenceParams::default()).expect("sequence");
    let scene = seq.scene();
    let stack = seq.layer_stack(0, 256, 3).expect("layers");
    // λ = 6 also reads the second slice of the packed camera maps.
    let deep = seq.layer_stack(0, 256, 6).expect("layers");
    let positions = seq.positions(0).expect("positions");
    let cameras = seq.cameras().to_vec();
    let mut checked = 0;
    for (device, queue, adapter) in support::devices() {
        let mut pass = LayeredPass::new(&device, 256).expect("pass");
        pass.set_mesh(&queue, &scene.topology, &positions)
            .expect("mesh");
        for (mode, k, layers) in [
            (BlendMode::Blend, 3, 3),
            (BlendMode::BestCamera, 3, 3),
            (BlendMode::Blend, 6, 3),
            (BlendMode::Blend, 6, 6),
        ] {
            let stack = if layers == 6 { &deep } else { &stack };
            pass.set_layers(&queue, stack).expect("layers");
            let rp = RenderParams {
                mode,
                k,
                layers,
                blend: fvv_core::blend::BlendRule::Paper,
                ..RenderParams::default()
            };
            for &h in &scene.heldout {
                let cam = &scene.cameras[h];
                let gpu = gpu_view(&device, &queue, &mut pass, cam, &cameras, &rp);
                let cpu = render(cam, &scene.topology, &positions, stack, &cameras, &rp)
                    .expect("cpu render");
                let (mut both, mut either, mut sum, mut max) = (0usize, 0usize, 0u64, 0u8);
                for (i, px) in cpu.data.iter().enumerate() {
                    let g = &gpu[4 * i..4 * i + 4];
                    let (gc, cc) = (g[3] > 0, px.w > 0.0);
                    if gc || cc {
                        either += 1;
                    }
                    if gc && cc {
                        both += 1;
                        for k in 0..3 {
                            let d = g[k].abs_diff(encode_u8(px[k]));
                            sum += u64::from(d);
                            max = max.max(d);
                        }
                    }
                }
                let mean = sum as f64 / (3 * both.max(1)) as f64;
                let iou = both as f64 / either.max(1) as f64;
                eprintln!(
                    "{adapter} {mode:?} k {k} λ {layers} {}: GPU vs CPU over {both} px: mean {mean:.3}/255, max {max}/255, coverage IoU {iou:.4}",
                    cam.name
                );
                assert!(
                    both > 1000,
                    "{}: the figure covers the view ({both} px)",
                    cam.name
                );
                assert!(iou > 0.98, "{}: coverage IoU {iou}", cam.name);
                assert!(mean <= 2.0, "{}: mean difference {mean}/255", cam.name);
                checked += 1;
            }
        }
        // Wrong inputs are refused, not drawn.
        let wrong = LayeredPass::new(&device, 128)
            .expect("pass")
            .set_layers(&queue, &stack);
        assert_eq!(
            wrong,
            Err(LayeredPassError::StackSize {
                got: 256,
                want: 128
            })
        );
    }
    assert!(checked >= 2, "held-out cameras rendered: {checked}");
}
