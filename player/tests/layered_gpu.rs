//! The GPU layered pass (`shaders/layered.wgsl`) against the CPU reference
//! `fvv_core::render::render`, pixel for pixel in 8-bit sRGB, for every
//! blend rule, on the built-in sample's held-out cameras and at a capture
//! camera. Needs a Vulkan or GL driver; CI installs Mesa's lavapipe
//! (Debian package mesa-vulkan-drivers).

mod support;

use fvv_core::blend::BlendRule;
use fvv_core::color::{decode_u8, encode_u8};
use fvv_core::render::{BlendMode, RenderParams, ViewGeometry, render, render_view};
use fvv_core::sequence::{Sequence, SequenceParams};
use fvv_player::layered::{MSAA_SAMPLES, msaa_supported};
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

/// A one-frame sample at 160² images (the folder lives as long as the
/// returned guard).
fn small_sample() -> (tempfile::TempDir, Sequence) {
    let dir = tempfile::tempdir().expect("tempdir");
    let params = fvv_samples::SampleParams {
        frames: 1,
        image_size: 160,
        uv_size: 256,
        ..Default::default()
    };
    fvv_samples::write_sample(dir.path(), &params, &|_, _| {}).expect("sample");
    let seq = Sequence::open(dir.path(), SequenceParams::default()).expect("sequence");
    (dir, seq)
}

#[test]
fn the_gpu_layered_render_matches_the_cpu_reference() {
    let (_dir, seq) = small_sample();
    let scene = seq.scene();
    let stack = seq.layer_stack(0, 256, 3).expect("layers");
    // λ = 6 also reads the second slice of the packed camera maps.
    let deep = seq.layer_stack(0, 256, 6).expect("layers");
    let positions = seq.positions(0).expect("positions");
    let cameras = seq.cameras().to_vec();
    let mut checked = 0;
    // (rule, view, GPU vs CPU by that rule, GPU vs CPU by Eq. 1)
    let mut distinct = Vec::new();
    for (device, queue, adapter) in support::devices() {
        let mut pass = LayeredPass::new(&device, 256).expect("pass");
        pass.set_mesh(&queue, &scene.topology, &positions)
            .expect("mesh");
        // Every rule at k 3 and λ 3 and 6 (λ 6 also reads the second
        // slice of the packed camera maps); Eq. 1 also at k 6 λ 3, and the
        // best camera alone.
        let mut cases = vec![(BlendMode::BestCamera, BlendRule::Paper, 3, 3)];
        for rule in BlendRule::ALL {
            cases.push((BlendMode::Blend, rule, 3, 3));
            cases.push((BlendMode::Blend, rule, 6, 6));
        }
        cases.push((BlendMode::Blend, BlendRule::Paper, 6, 3));
        // The held-out views, and a capture view (where the unstructured
        // lumigraph and natural neighbours give that camera all the weight).
        let mut views: Vec<usize> = scene.heldout.clone();
        views.extend(scene.capture.first().copied());
        for (mode, blend, k, layers) in cases {
            let stack = if layers == 6 { &deep } else { &stack };
            pass.set_layers(&queue, stack).expect("layers");
            let rp = RenderParams {
                mode,
                k,
                layers,
                blend,
                ..RenderParams::default()
            };
            for &h in &views {
                let cam = &scene.cameras[h];
                let gpu = gpu_view(&device, &queue, &mut pass, cam, &cameras, &rp);
                let cpu = render(cam, &scene.topology, &positions, stack, &cameras, &rp)
                    .expect("cpu render");
                let (mean, max, iou, both) = support::compare_view(&gpu, &cpu);
                // The rule is told apart: the same view by Eq. 1 on the CPU
                // is farther from this GPU view than its own rule's.
                let paper = RenderParams {
                    blend: BlendRule::Paper,
                    ..rp.clone()
                };
                let other = render(cam, &scene.topology, &positions, stack, &cameras, &paper)
                    .expect("cpu render");
                let (vs_paper, ..) = support::compare_view(&gpu, &other);
                eprintln!(
                    "{adapter} {mode:?} {blend} k {k} λ {layers} {}: GPU vs CPU over {both} px: mean {mean:.3}/255, max {max}/255, coverage IoU {iou:.4}; vs the CPU's Eq. 1 mean {vs_paper:.3}/255",
                    cam.name
                );
                if mode == BlendMode::Blend && blend != BlendRule::Paper {
                    distinct.push((blend, cam.name.clone(), mean, vs_paper));
                }
                assert!(
                    both > 1000,
                    "{}: the figure covers the view ({both} px)",
                    cam.name
                );
                assert!(iou > 0.98, "{blend} {}: coverage IoU {iou}", cam.name);
                assert!(
                    mean <= 2.0,
                    "{blend} {}: mean difference {mean}/255",
                    cam.name
                );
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
    assert!(checked >= 3 * 8, "views rendered: {checked}");
    // Over the views, each rule's GPU image is nearer its own CPU reference
    // than Eq. 1's, so a pass that blended every rule by Eq. 1 would fail.
    for rule in [BlendRule::Ulr, BlendRule::Natural] {
        let (own, paper) = distinct
            .iter()
            .filter(|d| d.0 == rule)
            .fold((0.0, 0.0), |acc, d| (acc.0 + d.2, acc.1 + d.3));
        eprintln!(
            "{rule}: summed mean difference to its own reference {own:.3}, to Eq. 1's {paper:.3}"
        );
        assert!(paper > 1.5 * own, "{rule}: {own} vs Eq. 1 {paper}");
    }
}

/// Multisampled (4×) view against the CPU's coverage-aware 3×3
/// supersampling: on silhouette pixels (partly covered on either side) the
/// alpha and premultiplied colour stay close to the reference, much closer
/// than the single-sampled view's all-or-nothing alpha; inside, the colour
/// is as at one sample.
/// Natural-neighbour views drawn from the list of cameras that weigh (the
/// default) equal those that gather every camera the taps name (the path
/// of views where more than 16 weigh).
#[test]
fn listed_natural_neighbours_equal_gathered_ones() {
    let (_dir, seq) = small_sample();
    let scene = seq.scene();
    let stack = seq.layer_stack(0, 256, 4).expect("layers");
    let positions = seq.positions(0).expect("positions");
    let cameras = seq.cameras().to_vec();
    let rp = RenderParams {
        blend: BlendRule::Natural,
        ..RenderParams::default()
    };
    let mut checked = 0;
    for (device, queue, adapter) in support::devices() {
        let mut pass = LayeredPass::new(&device, 256).expect("pass");
        pass.set_mesh(&queue, &scene.topology, &positions)
            .expect("mesh");
        pass.set_layers(&queue, &stack).expect("layers");
        let mut views: Vec<usize> = scene.heldout.clone();
        views.extend(scene.capture.first().copied());
        for &h in &views {
            let cam = &scene.cameras[h];
            pass.set_natural_listing(true);
            let listed_block = pass.view_block(cam, &cameras, &rp).expect("view");
            let listed = gpu_view(&device, &queue, &mut pass, cam, &cameras, &rp);
            pass.set_natural_listing(false);
            let gathered_block = pass.view_block(cam, &cameras, &rp).expect("view");
            let gathered = gpu_view(&device, &queue, &mut pass, cam, &cameras, &rp);
            // Two paths in the shader, not one twice.
            assert_ne!(listed_block, gathered_block, "{}", cam.name);
            let (sum, max, figure) = listed.chunks_exact(4).zip(gathered.chunks_exact(4)).fold(
                (0u64, 0u8, 0usize),
                |(s, m, n), (a, b)| {
                    let d = (0..4).map(|k| a[k].abs_diff(b[k])).max().unwrap_or(0);
                    (
                        s + (0..3).map(|k| u64::from(a[k].abs_diff(b[k]))).sum::<u64>(),
                        m.max(d),
                        n + usize::from(a[3] > 0 || b[3] > 0),
                    )
                },
            );
            let mean = sum as f64 / (3 * figure.max(1)) as f64;
            eprintln!(
                "{adapter} {}: listed vs gathered natural neighbours over {figure} px: mean {mean:.4}/255, max {max}/255",
                cam.name
            );
            assert!(figure > 1500, "{}: the figure is in view", cam.name);
            assert!(mean <= 0.05, "{}: mean {mean}/255", cam.name);
            assert!(max <= 2, "{}: max {max}/255", cam.name);
            checked += 1;
        }
    }
    assert!(checked >= 2, "views: {checked}");
}

#[test]
fn the_multisampled_view_matches_the_supersampled_cpu_reference() {
    let (_dir, seq) = small_sample();
    let scene = seq.scene();
    let stack = seq.layer_stack(0, 256, 3).expect("layers");
    let positions = seq.positions(0).expect("positions");
    let cameras = seq.cameras().to_vec();
    let rp = RenderParams {
        layers: 3,
        ..RenderParams::default()
    };
    let mut checked = 0;
    for (adapter, device, queue, name) in support::adapters_and_devices() {
        assert!(
            msaa_supported(&adapter),
            "{name}: WebGPU guarantees 4× for the target and depth formats"
        );
        let mut pass = LayeredPass::new(&device, 256).expect("pass");
        pass.set_mesh(&queue, &scene.topology, &positions)
            .expect("mesh");
        pass.set_layers(&queue, &stack).expect("layers");
        assert_eq!(pass.set_samples(2), Err(LayeredPassError::Samples(2)));
        let (mut edge_px, mut a1_sum, mut a4_sum) = (0usize, 0.0f64, 0.0f64);
        let (mut c1_sum, mut c4_sum, mut c4_max) = (0.0f64, 0.0f64, 0.0f64);
        let (mut inner_px, mut inner_sum, mut inner1_sum) = (0usize, 0u64, 0u64);
        for &h in &scene.heldout {
            let cam = &scene.cameras[h];
            pass.set_samples(1).expect("1 sample");
            let one = gpu_view(&device, &queue, &mut pass, cam, &cameras, &rp);
            pass.set_samples(MSAA_SAMPLES).expect("4 samples");
            let four = gpu_view(&device, &queue, &mut pass, cam, &cameras, &rp);
            let geo =
                ViewGeometry::with_samples(cam, &scene.topology, &positions, 3).expect("geometry");
            let cpu = render_view(&geo, &stack, &cameras, &rp).expect("cpu render");
            for (i, px) in cpu.data.iter().enumerate() {
                let g = &four[4 * i..4 * i + 4];
                let partial_cpu = px.w > 0.0 && px.w < 0.999;
                let partial_gpu = g[3] > 0 && g[3] < 255;
                if partial_cpu || partial_gpu {
                    edge_px += 1;
                    a1_sum += (f64::from(one[4 * i + 3]) / 255.0 - f64::from(px.w)).abs();
                    a4_sum += (f64::from(g[3]) / 255.0 - f64::from(px.w)).abs();
                    // Premultiplied linear light, as both hold it (in sRGB the
                    // steep curve near black magnifies faint edges).
                    for k in 0..3 {
                        let d = f64::from((decode_u8(g[k]) - px[k]).abs()) * 255.0;
                        c4_sum += d;
                        c4_max = c4_max.max(d);
                        c1_sum += f64::from((decode_u8(one[4 * i + k]) - px[k]).abs()) * 255.0;
                    }
                } else if g[3] == 255 && px.w >= 0.999 {
                    inner_px += 1;
                    for k in 0..3 {
                        let c = encode_u8(px[k] / px.w);
                        inner_sum += u64::from(g[k].abs_diff(c));
                        inner1_sum += u64::from(one[4 * i + k].abs_diff(c));
                    }
                }
            }
            checked += 1;
        }
        let n = edge_px.max(1) as f64;
        let (a1, a4) = (a1_sum / n, a4_sum / n);
        let (c1, c4) = (c1_sum / (3.0 * n), c4_sum / (3.0 * n));
        let inner = inner_sum as f64 / (3 * inner_px.max(1)) as f64;
        let inner1 = inner1_sum as f64 / (3 * inner_px.max(1)) as f64;
        eprintln!(
            "{name}: {edge_px} silhouette px over {} views: alpha vs CPU 3×3 mean {a4:.3} at {MSAA_SAMPLES}× (1 sample: {a1:.3}), premultiplied linear colour mean {c4:.2}/255 max {c4_max:.0}/255 (1 sample: {c1:.2}/255); {inner_px} interior px mean {inner:.3}/255 (1 sample: {inner1:.3}/255, sRGB)",
            scene.heldout.len()
        );
        assert!(edge_px > 500, "{name}: silhouettes found ({edge_px} px)");
        // 4 samples against 9 quantise coverage differently (steps of 1/4
        // and 1/9); the tolerance holds that, not a systematic error.
        assert!(a4 <= 0.15, "{name}: edge alpha mean difference {a4}");
        assert!(a4 < 0.6 * a1, "{name}: MSAA alpha {a4} vs one sample {a1}");
        assert!(
            c4 < 0.6 * c1,
            "{name}: MSAA edge colour {c4} vs one sample {c1}"
        );
        assert!(c4 <= 12.0, "{name}: edge colour mean difference {c4}/255");
        assert!(inner <= 2.0, "{name}: interior colour {inner}/255");
    }
    assert!(checked >= 2, "views: {checked}");
}
