//! The studio's 3D view rendered headless with wgpu and compared with the
//! CPU reference: `core`'s rasteriser, the same overlay texture sampled
//! bilinearly, the same head-light shading; and its *As played* mode
//! against `core`'s layered renderer over the view's background. Needs a
//! Vulkan or GL driver; CI installs Mesa's lavapipe (Debian package
//! mesa-vulkan-drivers).

use glam::Vec3;
use image::RgbaImage;

use fvv_app::studio::view3d::{self, MeshResources, Pending};
use fvv_core::camera::Camera;
use fvv_core::mesh::vertex_normals;
use fvv_core::raster::{NO_TRI, rasterize_camera, uv_to_texel};
use fvv_core::scene::Scene;
use fvv_core::texture::taps;

fn device() -> (wgpu::Adapter, wgpu::Device, wgpu::Queue) {
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
        .expect("no graphics adapter: install Mesa's software drivers (Debian: mesa-vulkan-drivers libvulkan1)");
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        required_limits:
            wgpu::Limits::downlevel_webgl2_defaults().using_resolution(adapter.limits()),
        ..Default::default()
    }))
    .expect("device");
    (adapter, device, queue)
}

/// The sample's first frame, a test overlay, a 200×240 view of it and
/// its uniforms.
struct View {
    scene: Scene,
    pos: Vec<Vec3>,
    tex: RgbaImage,
    cam: Camera,
    u: view3d::Uniforms,
}

fn view(dir: &std::path::Path) -> View {
    let params = fvv_samples::SampleParams {
        frames: 1,
        image_size: 64,
        uv_size: 64,
        ..Default::default()
    };
    fvv_samples::write_sample(dir, &params, &|_, _| {}).expect("sample");
    let scene = Scene::open(dir).expect("scene");
    let pos = scene.load_positions(0).expect("mesh");
    let target = Vec3::new(0.0, 0.95, 0.0);
    let cam = Camera::look_at(
        "v",
        200,
        240,
        40f32.to_radians(),
        Vec3::new(1.5, 1.6, 2.8),
        target,
    )
    .expect("camera");
    let u = view3d::uniforms_for(&cam, target);
    View {
        scene,
        pos,
        tex: overlay(256),
        cam,
        u,
    }
}

/// The view drawn by the studio's mesh pass at `samples` per pixel.
fn draw(device: &wgpu::Device, queue: &wgpu::Queue, v: &View, samples: u32) -> RgbaImage {
    let mut res = MeshResources::new(device, wgpu::TextureFormat::Rgba8Unorm, samples);
    let mut pending = Pending {
        vertices: Some(std::sync::Arc::new(view3d::vertices(
            &v.scene.topology,
            &v.pos,
        ))),
        overlay: Some(std::sync::Arc::new(v.tex.clone())),
        ..Pending::default()
    };
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
    res.draw(
        device,
        queue,
        &mut enc,
        &mut pending,
        &v.u,
        [v.cam.width, v.cam.height],
        None,
    );
    queue.submit([enc.finish()]);
    res.read_back(device, queue).expect("read back")
}

fn clear() -> [u8; 3] {
    [
        (0.12f64 * 255.0).round() as u8,
        (0.12f64 * 255.0).round() as u8,
        (0.13f64 * 255.0).round() as u8,
    ]
}

/// A texture with smooth gradients and a few sharp blocks, alpha 255.
fn overlay(size: u32) -> RgbaImage {
    RgbaImage::from_fn(size, size, |x, y| {
        let block = ((x / 16) + (y / 16)) % 2 == 0;
        image::Rgba([
            (x * 255 / size) as u8,
            (y * 255 / size) as u8,
            if block { 200 } else { 60 },
            255,
        ])
    })
}

fn cpu_reference(
    cam: &Camera,
    scene: &Scene,
    pos: &[Vec3],
    tex: &RgbaImage,
    u: &view3d::Uniforms,
) -> (Vec<bool>, Vec<[f32; 3]>) {
    let topo = &scene.topology;
    let vb = rasterize_camera(cam, pos, &topo.tris);
    let normals = vertex_normals(pos, &topo.tris);
    let eye = Vec3::new(u.eye_dir[0], u.eye_dir[1], u.eye_dir[2]);
    let mut covered = vec![false; vb.tri.len()];
    let mut rgb = vec![[0.0f32; 3]; vb.tri.len()];
    for i in 0..vb.tri.len() {
        if vb.tri[i] == NO_TRI {
            continue;
        }
        let b = vb.bary3(i);
        let t = vb.tri[i] as usize;
        let (tv, tu) = (topo.tris[t], topo.tri_uvs[t]);
        let uv = topo.uvs[tu[0] as usize] * b[0]
            + topo.uvs[tu[1] as usize] * b[1]
            + topo.uvs[tu[2] as usize] * b[2];
        let n = (normals[tv[0] as usize] * b[0]
            + normals[tv[1] as usize] * b[1]
            + normals[tv[2] as usize] * b[2])
            .normalize_or_zero();
        let xy = uv_to_texel(uv, tex.width(), tex.height());
        let Some(tp) = taps(tex.width(), tex.height(), xy.x, xy.y) else {
            continue;
        };
        let mut c = [0.0f32; 3];
        for (idx, w) in tp {
            for (k, ck) in c.iter_mut().enumerate() {
                *ck += tex.as_raw()[idx * 4 + k] as f32 / 255.0 * w;
            }
        }
        let shade = 1.0 + (0.35 + 0.65 * n.dot(eye).abs() - 1.0) * u.eye_dir[3];
        covered[i] = true;
        rgb[i] = c.map(|v| v * shade);
    }
    (covered, rgb)
}

#[test]
fn gpu_view_matches_cpu_reference() {
    let dir = tempfile::tempdir().expect("tempdir");
    let v = view(dir.path());
    let (_, device, queue) = device();
    let gpu = draw(&device, &queue, &v, 1);
    let (covered, rgb) = cpu_reference(&v.cam, &v.scene, &v.pos, &v.tex, &v.u);
    let clear = clear();
    let mut both = 0usize;
    let mut either = 0usize;
    let mut err = 0.0f64;
    for (i, px) in gpu.pixels().enumerate() {
        let g_cov = px.0[..3] != clear;
        if g_cov || covered[i] {
            either += 1;
        }
        if g_cov && covered[i] {
            both += 1;
            for (g, c) in px.0.iter().zip(&rgb[i]) {
                err += (*g as f64 / 255.0 - *c as f64).abs();
            }
        }
    }
    assert!(both > 3000, "the figure covers the view ({both} px)");
    let iou = both as f64 / either as f64;
    let mean = err / (3 * both) as f64;
    eprintln!(
        "GPU vs CPU: coverage IoU {iou:.4}, mean colour error {:.2}/255 over {both} px",
        mean * 255.0
    );
    assert!(iou > 0.985, "coverage IoU {iou}");
    assert!(
        mean < 3.0 / 255.0,
        "mean colour error {} /255",
        mean * 255.0
    );
}

/// With MSAA the view differs from the one-sample view only along
/// silhouettes and occlusion edges, where it blends the two sides. A pixel
/// the figure covers whole is shaded once, at a point inside the pixel
/// (centroid interpolation: the driver may pick a sample position rather
/// than the centre), so its colour lies within what the one-sample view
/// shows around it.
#[test]
fn multisampling_changes_only_edge_pixels() {
    let dir = tempfile::tempdir().expect("tempdir");
    let v = view(dir.path());
    let (adapter, device, queue) = device();
    let samples = view3d::msaa_samples(&adapter);
    assert_eq!(
        samples,
        fvv_player::layered::MSAA_SAMPLES,
        "Mesa's software drivers support 4× MSAA of RGBA8 and Depth32Float"
    );
    let one = draw(&device, &queue, &v, 1);
    let msaa = draw(&device, &queue, &v, samples);
    let (w, h) = (one.width(), one.height());
    let clear = clear();
    // A silhouette pixel: one whose 3×3 neighbourhood in the one-sample
    // view holds both figure and background.
    let covered = |x: u32, y: u32| one.get_pixel(x, y).0[..3] != clear;
    let mut edge_changed = 0usize;
    let mut blended = 0usize;
    let (mut interior, mut interior_outside) = (0usize, 0usize);
    for y in 0..h {
        for x in 0..w {
            let a = one.get_pixel(x, y).0;
            let b = msaa.get_pixel(x, y).0;
            let diff = (0..3).map(|k| a[k].abs_diff(b[k])).max().unwrap_or(0);
            let near_edge = (x.saturating_sub(1)..=(x + 1).min(w - 1)).any(|nx| {
                (y.saturating_sub(1)..=(y + 1).min(h - 1))
                    .any(|ny| covered(nx, ny) != covered(x, y))
            });
            if near_edge {
                if diff > 0 {
                    edge_changed += 1;
                }
                // Between the background and the figure's colour there.
                let lies_between = (0..3).all(|k| {
                    let (lo, hi) = if covered(x, y) {
                        (a[k].min(clear[k]), a[k].max(clear[k]))
                    } else {
                        (0, 255)
                    };
                    (lo..=hi).contains(&b[k])
                });
                if covered(x, y) && diff > 8 && lies_between {
                    blended += 1;
                }
            } else if covered(x, y) {
                // Within the one-sample 3×3 neighbourhood's range, ±2.
                interior += 1;
                let outside = (0..3).any(|k| {
                    let around = (x - 1..=x + 1)
                        .flat_map(|nx| (y - 1..=y + 1).map(move |ny| (nx, ny)))
                        .map(|(nx, ny)| one.get_pixel(nx, ny).0[k]);
                    let (lo, hi) = around.fold((255u8, 0u8), |(lo, hi), v| (lo.min(v), hi.max(v)));
                    b[k] < lo.saturating_sub(2) || b[k] > hi.saturating_add(2)
                });
                interior_outside += usize::from(outside);
            }
        }
    }
    eprintln!(
        "MSAA {samples}×: {edge_changed} silhouette pixels changed, {blended} blended; \
         {interior_outside} of {interior} interior pixels outside their neighbourhood"
    );
    assert!(
        edge_changed > 200,
        "MSAA changed {edge_changed} silhouette pixels"
    );
    assert!(
        blended > 100,
        "{blended} silhouette pixels blend figure and background"
    );
    // Inside the figure only occlusion edges (an arm before the body) may
    // step outside: a few percent of the pixels.
    assert!(interior > 3000, "{interior} interior pixels");
    assert!(
        (interior_outside as f64) < 0.03 * interior as f64,
        "{interior_outside} of {interior} interior pixels lie outside their one-sample neighbourhood"
    );
}

/// The studio's 3D view of `view` after `frame` was sent for the *As
/// played* mode (with the mesh at `positions` and a test overlay, which it
/// draws instead when the frame is refused), and what it reported.
fn draw_played(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    positions: &[Vec3],
    frame: std::sync::Arc<fvv_app::studio::view3d::PlayedFrame>,
    view: &fvv_app::studio::view3d::PlayedView,
) -> (MeshResources, Pending) {
    use std::sync::Arc;
    let cam = &view.viewer;
    let mut res = MeshResources::new(device, wgpu::TextureFormat::Rgba8Unorm, 1);
    let mut pending = Pending {
        vertices: Some(Arc::new(view3d::vertices(&frame.topology, positions))),
        overlay: Some(Arc::new(overlay(256))),
        played: Some(frame),
        ..Pending::default()
    };
    let u = view3d::uniforms_for(cam, Vec3::new(0.0, 0.95, 0.0));
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
    res.draw(
        device,
        queue,
        &mut enc,
        &mut pending,
        &u,
        [cam.width, cam.height],
        Some(view),
    );
    queue.submit([enc.finish()]);
    (res, pending)
}

/// The *As played* mode: the player's layered pass over the view's
/// background equals the CPU reference (`fvv_core::render::render`, laid
/// over the same background in linear light) within a mean of 2/255, on
/// the sample's held-out cameras, with the layered export's k, γ and λ.
/// A frame the renderer refuses is reported, and the mesh is drawn.
#[test]
fn the_played_view_is_the_players_render_over_the_background() {
    use std::sync::Arc;

    use fvv_app::studio::view3d::{PlayedFrame, PlayedView};
    use fvv_core::color::{decode_u8, encode_u8};
    use fvv_core::sequence::{Sequence, SequenceParams};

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
    let export = fvv_export::LayeredParams {
        uv_size: 256,
        ..fvv_export::LayeredParams::default()
    };
    let rp = fvv_app::studio::render_params(&export);
    assert_eq!((rp.k, rp.layers), (3, 4), "the exporter's k and λ");
    let stack = seq.layer_stack(0, 256, export.layers).expect("layers");
    let positions = seq.positions(0).expect("positions");
    let cameras = Arc::new(seq.cameras().to_vec());
    let frame = Arc::new(PlayedFrame {
        frame: 0,
        stack: stack.clone(),
        topology: scene.topology.clone(),
        positions: positions.clone(),
    });
    let bg = clear().map(decode_u8);
    let (_, device, queue) = device();
    let mut checked = 0;
    for &h in &scene.heldout {
        let cam = &scene.cameras[h];
        let view = PlayedView {
            viewer: cam.clone(),
            cameras: cameras.clone(),
            params: rp.clone(),
        };
        let (res, pending) = draw_played(&device, &queue, &positions, frame.clone(), &view);
        assert_eq!(pending.played_error, None);
        assert_eq!(res.played_frame(), Some(0));
        let gpu = res.read_back(&device, &queue).expect("read back");
        let cpu = fvv_core::render::render(cam, &scene.topology, &positions, &stack, &cameras, &rp)
            .expect("cpu render");
        // Over the pixels the figure touches: the background alone would
        // hide an error there.
        let (mut sum, mut touched, mut figure, mut background) = (0u64, 0usize, 0usize, 0usize);
        for (px, c) in gpu.pixels().zip(&cpu.data) {
            assert_eq!(px.0[3], 255, "the view is opaque");
            if c.w == 0.0 && px.0[..3] == clear() {
                background += 1;
                continue;
            }
            touched += 1;
            figure += usize::from(c.w >= 0.999);
            for k in 0..3 {
                let want = encode_u8(c[k] + bg[k] * (1.0 - c.w));
                sum += u64::from(px.0[k].abs_diff(want));
            }
        }
        let mean = sum as f64 / (3 * touched.max(1)) as f64;
        eprintln!(
            "played view {}: {touched} px touched by the figure ({figure} whole), {background} background px; mean {mean:.3}/255 over the touched against the CPU reference",
            cam.name
        );
        assert!(
            figure > 1500,
            "{}: the figure is in view ({figure} px)",
            cam.name
        );
        assert!(
            background > 5 * touched,
            "{}: the rest is the background ({background} px)",
            cam.name
        );
        assert!(mean <= 2.0, "{}: mean {mean}/255", cam.name);
        checked += 1;
    }
    assert!(checked >= 2, "held-out views: {checked}");

    // Positions that do not fit the topology: refused with the reason, and
    // the mesh is drawn instead (the view is not left blank).
    let bad = Arc::new(PlayedFrame {
        frame: 1,
        stack,
        topology: scene.topology.clone(),
        positions: positions[..positions.len() - 1].to_vec(),
    });
    let view = PlayedView {
        viewer: scene.cameras[scene.heldout[0]].clone(),
        cameras,
        params: rp,
    };
    let (res, pending) = draw_played(&device, &queue, &positions, bad, &view);
    let e = pending.played_error.expect("refused");
    assert!(e.contains("vertices") || e.contains("vertex"), "{e}");
    assert_eq!(res.played_frame(), None);
    let img = res.read_back(&device, &queue).expect("read back");
    let textured = img.pixels().filter(|p| p.0[..3] != clear()).count();
    assert!(textured > 1500, "the mesh is drawn instead ({textured} px)");
}
