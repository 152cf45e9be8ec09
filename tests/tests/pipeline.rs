//! Sample → layers → render → PSNR on the built-in sample, whose ground
//! truth is exact, plus the stress cases of the renderer: cameras inside
//! the mesh, behind it, grazing, and degenerate triangles.

use glam::Vec3;

use fvv_core::camera::Camera;
use fvv_core::eval::{EvalParams, evaluate};
use fvv_core::layers::{LayerParams, UvAtlas, build_layers};
use fvv_core::metrics::{MaskParams, psnr};
use fvv_core::progress::Progress;
use fvv_core::render::{BlendMode, RenderParams, render};
use fvv_core::scene::Scene;
use fvv_core::sequence::{Sequence, SequenceParams};
use fvv_tests::small_sample;

fn eval(scene: &Scene) -> fvv_core::eval::EvalReport {
    let params = EvalParams {
        uv_size: 512,
        ..Default::default()
    };
    let seq = Sequence::new(scene.clone(), SequenceParams::default()).expect("sequence");
    let progress = Progress::new();
    let r = evaluate(&seq, &params, &progress).expect("evaluation runs");
    assert_eq!(progress.done(), r.frames.len(), "progress counts frames");
    r
}

#[test]
fn exact_sample_reaches_quality_targets() {
    let dir = tempfile::tempdir().expect("tempdir");
    small_sample(dir.path(), 3, false);
    let scene = Scene::open(dir.path()).expect("scene");
    let r = eval(&scene);
    let cap = r.chosen.capture.as_ref().expect("capture").psnr_avg;
    let held = r.chosen.heldout.as_ref().expect("held-out").psnr_avg;
    // Measured 38.7 / 33.5 dB at these sizes; the full-size sample is higher.
    assert!(cap >= 36.0, "capture {cap}");
    assert!(held >= 31.0, "held-out {held}");
    let table: Vec<f64> = r
        .per_layers
        .iter()
        .map(|l| l.scores.capture.as_ref().expect("capture").psnr_avg)
        .collect();
    assert!(
        table[3] > table[0] + 2.0,
        "more layers help capture views: {table:?}"
    );
    let best = r.best_camera.heldout.as_ref().expect("best").psnr_avg;
    assert!(
        held > best + 1.0,
        "blending beats the best camera: {held} vs {best}"
    );
    let min = r.chosen.capture.as_ref().expect("capture").psnr_min;
    assert!(min > cap - 3.0, "no bad frame: min {min}, avg {cap}");
    assert_eq!(r.frames, vec![0, 1, 2]);
    assert!((1..=4).contains(&r.layers));
}

#[test]
fn proxy_sample_scores_below_exact_but_renders() {
    let dir = tempfile::tempdir().expect("tempdir");
    small_sample(dir.path(), 3, true);
    let scene = Scene::open(dir.path()).expect("scene");
    let r = eval(&scene);
    let held = r.chosen.heldout.as_ref().expect("held-out");
    // Frame 0 of the proxy is exact; later frames slide and are noisier.
    assert!(
        held.per_frame[0] > held.per_frame[2],
        "{:?}",
        held.per_frame
    );
    assert!(held.psnr_avg > 28.0, "{}", held.psnr_avg);
}

fn frame0() -> (
    tempfile::TempDir,
    Scene,
    Vec<Vec3>,
    Vec<Camera>,
    fvv_core::layers::LayerStack,
) {
    let dir = tempfile::tempdir().expect("tempdir");
    small_sample(dir.path(), 1, false);
    let seq = Sequence::open(dir.path(), SequenceParams::default()).expect("scene");
    let pos = seq.positions(0).expect("mesh");
    let stack = seq.build_stack(0, 256, 4).expect("layers");
    let cams = seq.cameras().to_vec();
    (dir, seq.scene().clone(), pos, cams, stack)
}

#[test]
fn capture_view_with_its_own_camera_reproduces_the_photograph() {
    let (_dir, scene, pos, cams, stack) = frame0();
    let photo = scene.load_image(scene.capture[2], 0).expect("photo");
    let own = RenderParams {
        k: 1,
        ..Default::default()
    };
    let img = render(&cams[2], &scene.topology, &pos, &stack, &cams, &own).expect("render");
    let p = psnr(&photo, &img, &MaskParams::default())
        .expect("size")
        .expect("mask");
    assert!(p > 33.0, "{p}");
    // The best-camera baseline is worse than the camera's own view.
    let best = RenderParams {
        mode: BlendMode::BestCamera,
        ..Default::default()
    };
    let b = render(&cams[2], &scene.topology, &pos, &stack, &cams, &best).expect("render");
    let pb = psnr(&photo, &b, &MaskParams::default())
        .expect("size")
        .expect("mask");
    assert!(p > pb, "{p} vs {pb}");
}

fn all_finite(img: &fvv_core::texture::LinearImage) -> bool {
    img.data
        .iter()
        .all(|v| v.is_finite() && v.w >= 0.0 && v.w <= 1.0)
}

#[test]
fn stress_views_stay_finite() {
    let (_dir, scene, pos, cams, stack) = frame0();
    let views = [
        // Inside the torso, looking out.
        (Vec3::new(0.0, 1.2, 0.0), Vec3::new(0.0, 1.2, 2.0)),
        // Behind the cameras, looking away from the figure.
        (Vec3::new(0.0, 1.3, 6.0), Vec3::new(0.0, 1.3, 9.0)),
        // Grazing: level with the top of the head.
        (Vec3::new(3.0, 1.78, 0.0), Vec3::new(0.0, 1.78, 0.0)),
        // Straight down from above.
        (Vec3::new(0.0, 5.0, 0.0), Vec3::new(0.0, 0.0, 0.0)),
        // Almost touching the skin.
        (Vec3::new(0.0, 1.2, 0.3), Vec3::new(0.0, 1.2, 0.0)),
    ];
    for (eye, target) in views {
        let cam = Camera::look_at("stress", 96, 64, 1.2, eye, target).expect("camera");
        for mode in [BlendMode::Blend, BlendMode::BestCamera] {
            let p = RenderParams {
                mode,
                ..Default::default()
            };
            let img = render(&cam, &scene.topology, &pos, &stack, &cams, &p).expect("render");
            assert!(all_finite(&img), "{eye} → {target}");
        }
    }
    // Looking away from the figure sees nothing.
    let away = Camera::look_at(
        "away",
        64,
        64,
        0.8,
        Vec3::new(0.0, 1.3, 6.0),
        Vec3::new(0.0, 1.3, 9.0),
    )
    .expect("camera");
    let img = render(
        &away,
        &scene.topology,
        &pos,
        &stack,
        &cams,
        &RenderParams::default(),
    )
    .expect("render");
    assert!(img.data.iter().all(|v| v.w == 0.0));
}

/// Frame 0's photographs of the capture cameras.
fn photographs(scene: &Scene) -> Vec<fvv_core::texture::LinearImage> {
    scene
        .capture
        .iter()
        .map(|&i| scene.load_image(i, 0).expect("image"))
        .collect()
}

/// Four layers at `size`² from `cams` and their photographs.
fn layers(
    scene: &Scene,
    pos: &[Vec3],
    cams: &[Camera],
    imgs: &[fvv_core::texture::LinearImage],
    size: u32,
) -> fvv_core::layers::LayerStack {
    let atlas = UvAtlas::new(&scene.topology, size, 4).expect("atlas");
    build_layers(
        &atlas,
        &scene.topology,
        pos,
        cams,
        imgs,
        &LayerParams::default(),
    )
    .expect("layers")
}

#[test]
fn degenerate_geometry_and_cameras_stay_finite() {
    let (_dir, scene, mut pos, cams, _) = frame0();
    let imgs = photographs(&scene);
    // Collapse every third vertex onto its neighbour: many zero-area triangles.
    for i in (0..pos.len() - 1).step_by(3) {
        pos[i] = pos[i + 1];
    }
    // A capture camera inside the figure and one behind another.
    let mut cams2 = cams.clone();
    cams2[0] = Camera::look_at(
        "inside",
        256,
        256,
        0.7,
        Vec3::new(0.0, 1.2, 0.0),
        Vec3::new(0.0, 1.2, 1.0),
    )
    .expect("camera");
    let stack = layers(&scene, &pos, &cams2, &imgs, 128);
    assert!(
        stack
            .layers
            .iter()
            .all(|l| l.pixels().all(|p| p.0[3] as usize <= cams2.len()))
    );
    let img = render(
        &cams[1],
        &scene.topology,
        &pos,
        &stack,
        &cams2,
        &RenderParams::default(),
    )
    .expect("render");
    assert!(all_finite(&img));
    assert!(img.data.iter().filter(|v| v.w > 0.0).count() > 1000);
}

#[test]
fn coincident_capture_cameras_render_with_every_rule() {
    let (_dir, scene, pos, cams, _) = frame0();
    let mut imgs = photographs(&scene);
    // Camera 0 twice: the same pose and photograph under two names, so
    // their view angles tie everywhere (the ULR threshold can fall on the
    // pair) and the natural-neighbour map has two sites at one point.
    let mut cams2 = cams.clone();
    let mut twin = cams[0].clone();
    twin.name = "twin".into();
    cams2.insert(1, twin);
    imgs.insert(1, imgs[0].clone());
    for size in [1, 64] {
        let stack = layers(&scene, &pos, &cams2, &imgs, size);
        // From the twins' own pose, and from a third of the way to camera 1,
        // where the twins are the nearest pair.
        let target = fvv_core::mesh::centroid(&pos);
        let (c0, c1) = (cams[0].centre() - target, cams[1].centre() - target);
        let between = Camera::look_at("between", 128, 128, 0.8, target + c0.lerp(c1, 0.3), target)
            .expect("camera");
        for cam in [&cams[0], &between] {
            let best = RenderParams {
                mode: BlendMode::BestCamera,
                ..RenderParams::default()
            };
            let drawn = |p: &RenderParams| {
                let img = render(cam, &scene.topology, &pos, &stack, &cams2, p).expect("render");
                assert!(all_finite(&img), "{p:?} at {size}²");
                img.data.iter().filter(|v| v.w > 0.5).count()
            };
            let reference = drawn(&best);
            // A 1×1 atlas may hold no chart texel at all: then nothing is
            // drawn, which is all it can do.
            assert!(
                size == 1 || reference > 500,
                "{reference} pixels at {size}²"
            );
            for rule in fvv_core::blend::BlendRule::ALL {
                for k in [1, 2, 3] {
                    let p = RenderParams {
                        blend: rule,
                        k,
                        ..RenderParams::default()
                    };
                    // Every rule draws what the best camera draws.
                    let covered = drawn(&p);
                    assert!(
                        covered.abs_diff(reference) * 100 <= reference,
                        "{rule} k {k} at {size}² from {}: {covered} pixels, best camera {reference}",
                        cam.name
                    );
                }
            }
        }
    }
}
