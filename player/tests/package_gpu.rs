//! A layered package played by the GPU player against the CPU reference
//! renderer on what the package holds (decoded layers, quantised
//! positions), on the built-in sample's held-out cameras, on every
//! backend here (lavapipe samples the package's ASTC only after the
//! player decodes it; llvmpipe's GL samples it natively), and the stream's
//! ring and seeks.

mod support;

use std::time::Duration;

use fvv_core::blend::BlendRule;
use fvv_core::color::encode_u8;
use fvv_core::progress::Progress;
use fvv_core::render::{RenderParams, render};
use fvv_core::sequence::{Sequence, SequenceParams};
use fvv_export::layered::stored_blend_rule;
use fvv_export::{LayeredParams, LayeredReadback, export_layered};
use fvv_package::TextureFormat;
use fvv_player::formats::Upload;
use fvv_player::{FrameStream, LAYERED_TARGET_FORMAT, Player, RelitPlayer, StreamParams, relight};

const UV: u32 = 256;

fn sample_package(
    dir: &std::path::Path,
    frames: usize,
    format: TextureFormat,
) -> (Sequence, std::path::PathBuf) {
    sample_package_blended(dir, frames, format, &[BlendRule::default()])
        .pop()
        .expect("one package")
}

/// The sample as one package per blend rule in `rules` (the same scene).
fn sample_package_blended(
    dir: &std::path::Path,
    frames: usize,
    format: TextureFormat,
    rules: &[BlendRule],
) -> Vec<(Sequence, std::path::PathBuf)> {
    let params = fvv_samples::SampleParams {
        frames,
        image_size: 160,
        uv_size: UV,
        ..Default::default()
    };
    fvv_samples::write_sample(&dir.join("scene"), &params, &|_, _| {}).expect("sample");
    let mut out = Vec::new();
    for &rule in rules {
        let seq = Sequence::open(&dir.join("scene"), SequenceParams::default()).expect("sequence");
        let path = dir.join(format!("sample_{rule}.fvvpkg"));
        let mut p = LayeredParams {
            uv_size: UV,
            layers: 3,
            format,
            ..LayeredParams::default()
        };
        p.blend.rule = stored_blend_rule(rule);
        export_layered(&seq, &path, &p, &Progress::new())
            .expect("export")
            .expect("not cancelled");
        out.push((seq, path));
    }
    out
}

fn target(device: &wgpu::Device, cam: &fvv_core::camera::Camera) -> wgpu::Texture {
    device.create_texture(&wgpu::TextureDescriptor {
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
    })
}

fn gpu_view(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    player: &mut Player,
    cam: &fvv_core::camera::Camera,
) -> Vec<u8> {
    let target = target(device, cam);
    let view = target.create_view(&wgpu::TextureViewDescriptor::default());
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
    player.encode(queue, &mut enc, cam, &view).expect("encode");
    queue.submit([enc.finish()]);
    relight::read_rgba8(device, queue, &target).expect("read back")
}

#[test]
fn the_player_renders_a_package_as_the_cpu_reference_does() {
    let dir = tempfile::tempdir().expect("tempdir");
    let packages =
        sample_package_blended(dir.path(), 2, TextureFormat::Astc8x8Srgb, &BlendRule::ALL);
    let mut checked = 0;
    let mut paths = Vec::new();
    let devices = support::devices();
    for (rule, (seq, pkg)) in BlendRule::ALL.into_iter().zip(&packages) {
        let scene = seq.scene();
        let mut readback = LayeredReadback::open(pkg, seq).expect("readback");
        for (device, queue, adapter) in &devices {
            let native = device
                .features()
                .contains(wgpu::Features::TEXTURE_COMPRESSION_ASTC);
            // The chosen path (native where the device samples ASTC), and the
            // decoded one forced where it does.
            let mut choices = vec![None];
            if native {
                choices.push(Some(Upload::Decoded));
            } else {
                assert!(
                    Player::open_with(
                        device,
                        pkg,
                        2,
                        Some(Upload::Native(wgpu::TextureFormat::Bc7RgbaUnormSrgb))
                    )
                    .is_err(),
                    "{adapter}: no ASTC, no native path"
                );
            }
            for choice in choices {
                let mut player = Player::open_with(device, pkg, 2, choice).expect("player");
                assert_eq!(
                    player.params.blend, rule,
                    "the player blends by the manifest's rule"
                );
                if choice.is_none() {
                    assert_eq!(
                        matches!(player.upload(), Upload::Native(_)),
                        native,
                        "{adapter}: the upload path follows the device's features"
                    );
                }
                paths.push(player.upload());
                let cameras = player.cameras().to_vec();
                assert_eq!(cameras.len(), seq.cameras().len());
                // The manifest's cameras are the capture's.
                for (a, b) in cameras.iter().zip(seq.cameras()) {
                    assert!(a.centre().distance(b.centre()) < 1e-5);
                    let p = b.centre() + glam::Vec3::new(0.1, 0.2, 0.0);
                    let (pa, pb) = (a.project(p), b.project(p));
                    assert_eq!(pa.is_some(), pb.is_some());
                }
                for frame in [1u32, 0] {
                    player
                        .show(queue, frame, Duration::from_secs(60))
                        .expect("show")
                        .expect("loaded in time");
                    let base = seq.positions(frame as usize).expect("positions");
                    let (positions, stack) = readback.frame(frame, base).expect("package frame");
                    let rp = RenderParams {
                        layers: 3,
                        ..player.params.clone()
                    };
                    for &h in &scene.heldout {
                        let cam = &scene.cameras[h];
                        let gpu = gpu_view(device, queue, &mut player, cam);
                        let cpu =
                            render(cam, &scene.topology, &positions, &stack, seq.cameras(), &rp)
                                .expect("cpu render");
                        let (mean, max, iou, both) = support::compare_view(&gpu, &cpu);
                        eprintln!(
                            "{adapter} {rule} {:?} frame {frame} {}: player vs CPU on the package over {both} px: mean {mean:.3}/255, max {max}/255, IoU {iou:.4}",
                            player.upload(),
                            cam.name
                        );
                        assert!(both > 1000, "{}: the figure covers the view", cam.name);
                        assert!(iou > 0.98, "{rule} {}: coverage IoU {iou}", cam.name);
                        assert!(
                            mean <= 2.0,
                            "{rule} {}: mean difference {mean}/255",
                            cam.name
                        );
                        checked += 1;
                    }
                }
            }
        }
    }
    assert!(checked >= 3 * 4, "views compared: {checked}");
    eprintln!("upload paths exercised: {paths:?}");
}

#[test]
fn the_stream_holds_a_bounded_ring_and_seeks() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (_seq, pkg) = sample_package(dir.path(), 6, TextureFormat::Rgba8Srgb);
    let params = StreamParams {
        ring: 2,
        upload: Upload::Decoded,
        relit: false,
    };
    let (info, stream) = FrameStream::open(&pkg, &params).expect("stream");
    assert_eq!(stream.frame_count(), 6);
    assert_eq!(info.format, TextureFormat::Rgba8Srgb);
    let wait = Duration::from_secs(60);
    let first = stream.get(0, wait).expect("get").expect("frame 0");
    assert_eq!(first.index, 0);
    assert_eq!(first.layers.len(), 3);
    assert_eq!(first.layers[0].colour.len(), (UV * UV * 4) as usize);
    // The loader fills the ring and stops there.
    std::thread::sleep(Duration::from_millis(300));
    assert!(
        stream.resident() <= 2,
        "ring of 2 holds {}",
        stream.resident()
    );
    // Play order, then a seek back, then past the end (looping).
    for f in [1u32, 2, 3, 1, 5, 0] {
        let got = stream.get(f, wait).expect("get").expect("loaded");
        assert_eq!(got.index, f);
        assert!(stream.resident() <= 2);
    }
    assert!(stream.get(6, wait).is_err());
    // The same frame as the layers the export wrote, texel for texel.
    let again = stream.get(0, wait).expect("get").expect("frame 0");
    assert_eq!(again.layers, first.layers);
    assert!(again.bytes_read > 0);
}

/// The relit player (the loader's surface and shadows, the WGSL relight
/// pass, the mesh textured with its atlas) against the CPU reference
/// (`relight_texels`, `texture_view`) on the same frame's inputs, on every
/// held-out camera, on each backend.
#[test]
fn the_relit_player_renders_a_package_as_the_cpu_reference_does() {
    let dir = tempfile::tempdir().expect("tempdir");
    let params = fvv_samples::SampleParams {
        frames: 2,
        image_size: 160,
        uv_size: UV,
        ..Default::default()
    };
    fvv_samples::write_sample(&dir.path().join("scene"), &params, &|_, _| {}).expect("sample");
    let seq =
        Sequence::open(&dir.path().join("scene"), SequenceParams::default()).expect("sequence");
    let pkg = dir.path().join("relit.fvvpkg");
    let mut rp = fvv_export::RelitParams {
        uv_size: UV,
        ..fvv_export::RelitParams::default()
    };
    rp.estimate.detail.sigma = fvv_core::relight::default_sigma(UV);
    fvv_export::export_relit(&seq, &pkg, &rp, &Progress::new())
        .expect("export")
        .expect("not cancelled");
    let scene = seq.scene();
    let mut checked = 0;
    for (device, queue, adapter) in support::devices() {
        let mut player = RelitPlayer::open(&device, &pkg, 2).expect("relit player");
        for frame in [1u32, 0] {
            player
                .show(&queue, frame, Duration::from_secs(60))
                .expect("show")
                .expect("loaded in time");
            let f = player.shown_frame().expect("shown");
            let r = f.relit.as_ref().expect("relit data");
            let ctx = player.context();
            for &h in &scene.heldout {
                let cam = &scene.cameras[h];
                let tex = target(&device, cam);
                let view = tex.create_view(&wgpu::TextureViewDescriptor::default());
                let mut enc =
                    device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
                player.encode(&queue, &mut enc, cam, &view).expect("encode");
                queue.submit([enc.finish()]);
                let gpu = relight::read_rgba8(&device, &queue, &tex).expect("read back");
                let texels = fvv_core::relight::relight_texels(&fvv_core::relight::RelightInput {
                    surface: &r.surface,
                    labels: &r.labels,
                    detail: &r.detail,
                    materials: &ctx.materials,
                    lighting: &ctx.lighting,
                    shadows: &r.shadows,
                    eye: cam.centre(),
                })
                .expect("cpu relight");
                let geom = fvv_core::render::ViewGeometry::new(cam, &ctx.topology, &r.positions)
                    .expect("geometry");
                let cpu = fvv_core::relight::texture_view(&geom, &texels, UV);
                let (mean, max, iou, both) = support::compare_view(&gpu, &cpu);
                eprintln!(
                    "{adapter} relit frame {frame} {}: player vs CPU over {both} px: mean {mean:.3}/255, max {max}/255, IoU {iou:.4}",
                    cam.name
                );
                assert!(both > 1000, "{}: the figure covers the view", cam.name);
                assert!(iou > 0.98, "{}: coverage IoU {iou}", cam.name);
                assert!(mean <= 2.0, "{}: mean difference {mean}/255", cam.name);
                checked += 1;
                if frame == 0 && h == scene.heldout[0] {
                    backdrop_matches_the_cpu(&device, &queue, &adapter, &mut player, cam, &gpu);
                }
            }
        }
    }
    assert!(checked >= 4, "views compared: {checked}");
}

/// With the backdrop on, every pixel the figure leaves free is the sky or
/// the floor as the CPU lights them (`shade` with the floor's albedo, the
/// figure's `ShadowMap::lit`), and the figure casts a visible shadow.
fn backdrop_matches_the_cpu(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    adapter: &str,
    player: &mut RelitPlayer,
    cam: &fvv_core::camera::Camera,
    figure: &[u8],
) {
    let b = player.default_backdrop();
    player.set_backdrop(Some(b));
    let tex = target(device, cam);
    let view = tex.create_view(&wgpu::TextureViewDescriptor::default());
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
    player.encode(queue, &mut enc, cam, &view).expect("encode");
    queue.submit([enc.finish()]);
    let gpu = relight::read_rgba8(device, queue, &tex).expect("read back");
    player.set_backdrop(None);
    let f = player.shown_frame().expect("shown");
    let r = f.relit.as_ref().expect("relit");
    let ctx = player.context();
    let floor = fvv_core::relight::MaterialParams {
        kd: b.floor_albedo,
        is: 0.0,
        rho: 0.0,
    };
    let sky = |d: glam::Vec3| {
        let up = d.y.clamp(0.0, 1.0);
        let down = (-d.y * 4.0).clamp(0.0, 1.0);
        let c = b.sky_horizon.lerp(b.sky_zenith, up.sqrt());
        c.lerp(b.sky_horizon * 0.5, down)
    };
    let (mut sum, mut n, mut max, mut shadowed, mut floor_px) = (0u64, 0usize, 0u8, 0usize, 0usize);
    for y in 0..cam.height {
        for x in 0..cam.width {
            let i = (y * cam.width + x) as usize;
            if figure[4 * i + 3] > 0 {
                continue;
            }
            let (o, d) = cam.pixel_ray(x as f32 + 0.5, y as f32 + 0.5);
            let t = (b.floor_y - o.y) / d.y;
            let p = o + d * t;
            let on_floor = t > 0.0
                && (p.x - b.centre.x).abs() <= b.half_side
                && (p.z - b.centre.y).abs() <= b.half_side;
            let expect = if on_floor {
                let up = glam::Vec3::Y;
                let lit: Vec<f32> = r.shadows.iter().map(|m| m.lit(p, up)).collect();
                floor_px += 1;
                shadowed += usize::from(lit.first().is_some_and(|&l| l < 0.5));
                fvv_core::relight::shade(
                    &floor,
                    glam::Vec3::ZERO,
                    up,
                    p,
                    cam.centre(),
                    &ctx.lighting,
                    &lit,
                )
            } else {
                sky(d)
            };
            for k in 0..3 {
                let dk = gpu[4 * i + k].abs_diff(encode_u8(expect[k].clamp(0.0, 1.0)));
                sum += u64::from(dk);
                max = max.max(dk);
            }
            n += 1;
        }
    }
    let mean = sum as f64 / (3 * n.max(1)) as f64;
    eprintln!(
        "{adapter} backdrop {}: {n} px ({floor_px} floor, {shadowed} in the figure's shadow): mean {mean:.3}/255, max {max}/255",
        cam.name
    );
    assert!(
        floor_px > 1000 && shadowed > 50,
        "{floor_px} floor px, {shadowed} shadowed"
    );
    assert!(mean <= 2.0, "backdrop mean difference {mean}/255");
}
