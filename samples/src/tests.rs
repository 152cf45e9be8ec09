//! End-to-end tests of the sample writer: files read back through the
//! scene reader, ground-truth labels, the proxy's drift, determinism.

use super::*;
use fvv_core::raster::{NO_TRI, rasterize_uv};
use fvv_core::scene::Scene;

fn tiny(proxy: bool) -> SampleParams {
    SampleParams {
        frames: 2,
        image_size: 64,
        uv_size: 128,
        proxy,
        ..SampleParams::default()
    }
}

fn no_progress(_: usize, _: usize) {}

#[test]
fn labels_cover_the_charts_with_all_materials() {
    let fig = Figure::new();
    let size = 1024;
    let map = label_map(&fig, fig.uv_st(), size);
    let topo = fig.topology();
    let vb = rasterize_uv(&topo.uvs, &topo.tri_uvs, size, size);
    let mut counts = [0usize; 6];
    for (i, &id) in map.ids.iter().enumerate() {
        // 0 exactly where no triangle is: never inside a chart, never outside.
        assert_eq!(id == 0, vb.tri[i] == NO_TRI, "texel {i}");
        counts[id as usize] += 1;
    }
    let labelled: usize = counts[1..].iter().sum();
    assert!(labelled as f64 > 0.45 * (size * size) as f64, "{counts:?}");
    let share = |id: usize| counts[id] as f64 / labelled as f64;
    // Plausible shares for a clothed figure: trousers and shirt dominate.
    assert!((0.12..0.35).contains(&share(1)), "skin {}", share(1));
    assert!((0.02..0.10).contains(&share(2)), "hair {}", share(2));
    assert!((0.15..0.45).contains(&share(3)), "shirt {}", share(3));
    assert!((0.25..0.55).contains(&share(4)), "trousers {}", share(4));
    assert!((0.03..0.15).contains(&share(5)), "shoes {}", share(5));
    // The inside of every chart's ring grid is covered (the only holes are
    // between the pole fans at the chart's ends).
    for c in fig.charts() {
        for k in 1..10 {
            let uv = c.uv(glam::Vec2::new(k as f32 / 10.0, 0.5));
            let (x, y) = (
                (uv.x * size as f32) as usize,
                ((1.0 - uv.y) * size as f32) as usize,
            );
            assert_ne!(map.ids[y * size as usize + x], 0, "hole in chart {c:?}");
        }
    }
}

#[test]
fn proxy_labels_drift_slowly() {
    let fig = Figure::new();
    let size = 1024;
    let base = label_map(&fig, fig.uv_st(), size);
    assert_eq!(label_map(&fig, &fig.proxy_uv_st(0), size), base);
    let changed = |frame: usize| {
        let m = label_map(&fig, &fig.proxy_uv_st(frame), size);
        let n = m.ids.iter().zip(&base.ids).filter(|(a, b)| a != b).count();
        // The covered texels never change: the proxy keeps frame 0's UVs.
        assert!(
            m.ids
                .iter()
                .zip(&base.ids)
                .all(|(a, b)| (*a == 0) == (*b == 0))
        );
        n as f64 / base.ids.iter().filter(|&&v| v != 0).count() as f64
    };
    let (one, last) = (changed(1), changed(59));
    assert!(one > 0.0 && one < 0.01, "frame 1: {one}");
    assert!(last > one && last < 0.10, "frame 59: {last}");
}

#[test]
fn proxy_uv_flow_carries_the_labels() {
    check_proxy_uv_flow(&Figure::new(), (10, 150), (1.0, 10.0));
}

/// At another drift scale the flow still follows the labels `proxy_uv_st`
/// draws, and moves them as much further as the scale says.
#[test]
fn proxy_uv_flow_follows_a_scaled_drift() {
    let params = SampleParams {
        frames: 120,
        drift: 2.0,
        proxy: true,
        ..SampleParams::default()
    };
    let fig = Figure::for_sample(&params).expect("valid scale");
    let (from, to) = (10, 119);
    let mean = |fig: &Figure| {
        let flow = fig.proxy_uv_flow(from, to, 512);
        let moved: Vec<f64> = flow
            .iter()
            .flatten()
            .map(|d| f64::from(d[0].hypot(d[1])))
            .collect();
        moved.iter().sum::<f64>() / moved.len() as f64
    };
    let ratio = mean(&fig) / mean(&Figure::new());
    assert!((ratio - 2.0).abs() < 0.1, "twice the scale moves {ratio}×");
    check_proxy_uv_flow(&fig, (from, to), (2.0, 20.0));
}

/// Following `fig.proxy_uv_flow(from, to)` from a texel whose label changed
/// between the frames finds its old label again; the mean motion is in
/// `motion` texels.
fn check_proxy_uv_flow(fig: &Figure, (from, to): (usize, usize), motion: (f64, f64)) {
    let size = 512;
    let a = label_map(fig, &fig.proxy_uv_st(from), size);
    let b = label_map(fig, &fig.proxy_uv_st(to), size);
    let flow = fig.proxy_uv_flow(from, to, size);
    assert!(
        fig.proxy_uv_flow(7, 7, size)
            .iter()
            .flatten()
            .all(|d| d[0].abs() < 1e-3 && d[1].abs() < 1e-3)
    );
    // Where the label under a texel changed between the frames, following
    // the flow must find the old label again; staying put, by definition,
    // does not.
    let (mut moved, mut changed, mut found, mut total) = (0.0f64, 0, 0, 0);
    for (i, d) in flow.iter().enumerate() {
        let Some([dx, dy]) = *d else { continue };
        total += 1;
        moved += f64::from(dx.hypot(dy));
        if b.ids[i] == a.ids[i] {
            continue;
        }
        changed += 1;
        let x = ((i as u32 % size) as f32 + dx).round() as u32;
        let y = ((i as u32 / size) as f32 + dy).round() as u32;
        found += usize::from(x < size && y < size && b.ids[(y * size + x) as usize] == a.ids[i]);
    }
    let covered = a.ids.iter().filter(|&&v| v != 0).count();
    assert!(total as f64 > 0.9 * covered as f64, "{total} of {covered}");
    assert!(changed > 500, "{changed} labels changed");
    let found = found as f64 / changed as f64;
    assert!(found > 0.9, "flow recovers {found} of the changed labels");
    let moved = moved / f64::from(total);
    assert!(
        moved > motion.0 && moved < motion.1,
        "mean motion {moved}, not in {motion:?}"
    );
}

#[test]
fn tiny_sample_reads_back() {
    let dir = tempfile::tempdir().expect("tempdir");
    let calls = std::sync::Mutex::new(Vec::new());
    let progress = |d: usize, t: usize| calls.lock().expect("lock").push((d, t));
    write_sample(dir.path(), &tiny(false), &progress).expect("write");
    let mut calls = calls.into_inner().expect("lock");
    calls.sort();
    assert_eq!(calls, vec![(0, 2), (1, 2), (2, 2)]);

    let scene = Scene::open(dir.path()).expect("open");
    assert_eq!(scene.frames(), 2);
    assert_eq!(scene.capture.len(), 8);
    assert_eq!(scene.heldout.len(), 8);
    assert_eq!(scene.cameras[0].name, "cap_00");
    assert_eq!(scene.cameras[8].name, "nov_00");
    assert_eq!(scene.file.materials.len(), 5);
    let l = scene.capture_light().expect("light");
    assert!((l - capture_light()).length() < 1e-6);

    let fig = Figure::new();
    // Same faces; UVs equal up to the OBJ's six decimals.
    scene
        .topology
        .check_same(fig.topology())
        .expect("same topology");
    for frame in 0..2 {
        let p = scene.load_positions(frame).expect("positions");
        let want = fig.positions(frame, 2);
        assert!(p.iter().zip(&want).all(|(a, b)| (*a - *b).length() < 1e-5));
        for cam in 0..16 {
            let img = scene.load_image(cam, frame).expect("image");
            let covered = img.data.iter().filter(|v| v.w > 0.5).count();
            // The figure fills a fair part of the frame from every side.
            assert!(
                covered > 200 && covered < 64 * 64 / 2,
                "cam {cam}: {covered}"
            );
        }
        for &cam in &scene.heldout {
            let relit = scene
                .load_relit(cam, frame)
                .expect("relit")
                .expect("present");
            let img = scene.load_image(cam, frame).expect("image");
            // Same silhouette, different light.
            let same_mask = relit
                .data
                .iter()
                .zip(&img.data)
                .all(|(a, b)| (a.w > 0.5) == (b.w > 0.5));
            assert!(same_mask);
            assert_ne!(relit, img);
        }
        let labels = scene.load_labels(frame).expect("labels").expect("present");
        assert_eq!((labels.width, labels.height), (128, 128));
        for id in 1..=5u8 {
            assert!(labels.ids.contains(&id), "material {id} missing");
        }
    }
    assert!(
        scene.load_relit(0, 0).is_err(),
        "capture cameras have no relit images"
    );
}

#[test]
fn proxy_sample_keeps_images_and_moves_labels() {
    let exact = tempfile::tempdir().expect("tempdir");
    let proxy = tempfile::tempdir().expect("tempdir");
    write_sample(exact.path(), &tiny(false), &no_progress).expect("write");
    // The drift grows by 0.0005 of a chart per frame (0.03 after 60
    // frames), well under a texel of a 128² map at frame 1: use 1024².
    let mut params = tiny(true);
    params.uv_size = 1024;
    write_sample(proxy.path(), &params, &no_progress).expect("write");
    let a = Scene::open(exact.path()).expect("open");
    let b = Scene::open(proxy.path()).expect("open");
    a.topology
        .check_same(&b.topology)
        .expect("the proxy keeps the topology and UVs");
    // Images show the true surface in both variants, byte for byte.
    for rel in [
        "images/cap_03/frame_0001.png",
        "images_relit/nov_05/frame_0001.png",
    ] {
        let x = std::fs::read(exact.path().join(rel)).expect("read");
        let y = std::fs::read(proxy.path().join(rel)).expect("read");
        assert!(x == y, "{rel} differs");
    }
    // Frame 0 is exact; frame 1 has slid.
    let pa = a.load_positions(1).expect("positions");
    let pb = b.load_positions(1).expect("positions");
    assert_eq!(
        a.load_positions(0).expect("p"),
        b.load_positions(0).expect("p")
    );
    assert!(pa.iter().zip(&pb).any(|(x, y)| (*x - *y).length() > 1e-4));
    let l0 = b.load_labels(0).expect("labels").expect("present");
    let l1 = b.load_labels(1).expect("labels").expect("present");
    let diff = l0.ids.iter().zip(&l1.ids).filter(|(x, y)| x != y).count();
    let covered = l0.ids.iter().filter(|&&v| v != 0).count();
    assert!(diff > 0, "labels must drift");
    assert!((diff as f64) < 0.1 * covered as f64, "{diff} of {covered}");
}

#[test]
fn turning_changes_the_shading_but_not_the_labels() {
    let plain = tempfile::tempdir().expect("tempdir");
    let turned = tempfile::tempdir().expect("tempdir");
    write_sample(plain.path(), &tiny(true), &no_progress).expect("write");
    let params = SampleParams {
        turn_degrees: 90.0,
        ..tiny(true)
    };
    write_sample(turned.path(), &params, &no_progress).expect("write");
    let read = |d: &tempfile::TempDir, rel: &str| std::fs::read(d.path().join(rel)).expect("read");
    for rel in ["labels_uv/frame_0000.png", "labels_uv/frame_0001.png"] {
        assert!(read(&plain, rel) == read(&turned, rel), "{rel} changed");
    }
    assert!(
        read(&plain, "images/cap_00/frame_0000.png")
            == read(&turned, "images/cap_00/frame_0000.png")
    );
    assert!(
        read(&plain, "images/cap_00/frame_0001.png")
            != read(&turned, "images/cap_00/frame_0001.png")
    );
    // Frame 1 of 2 is turned by the whole 90°: the proxy mesh turned with it.
    let a = Scene::open(plain.path()).expect("open");
    let b = Scene::open(turned.path()).expect("open");
    let (pa, pb) = (
        a.load_positions(1).expect("p"),
        b.load_positions(1).expect("p"),
    );
    let q = glam::Quat::from_rotation_y(90f32.to_radians());
    assert!(
        pa.iter()
            .zip(&pb)
            .all(|(x, y)| (q * *x - *y).length() < 1e-4)
    );
}

#[test]
fn a_larger_drift_moves_more_labels() {
    let base = tempfile::tempdir().expect("tempdir");
    let far = tempfile::tempdir().expect("tempdir");
    let mut params = tiny(true);
    params.uv_size = 512;
    params.image_size = 16;
    params.frames = 40;
    let changed = |dir: &tempfile::TempDir, p: &SampleParams| {
        write_sample(dir.path(), p, &no_progress).expect("write");
        let scene = Scene::open(dir.path()).expect("open");
        let l0 = scene.load_labels(0).expect("labels").expect("present");
        let l1 = scene.load_labels(39).expect("labels").expect("present");
        l0.ids.iter().zip(&l1.ids).filter(|(x, y)| x != y).count() as f64
    };
    let one = changed(&base, &params);
    params.drift = 2.0;
    let two = changed(&far, &params);
    assert!(
        one > 0.0 && (1.7..2.3).contains(&(two / one)),
        "{one} {two}"
    );
}

#[test]
fn output_is_deterministic() {
    let a = tempfile::tempdir().expect("tempdir");
    let b = tempfile::tempdir().expect("tempdir");
    write_sample(a.path(), &tiny(true), &no_progress).expect("write");
    write_sample(b.path(), &tiny(true), &no_progress).expect("write");
    for rel in [
        "scene.json",
        "images/nov_02/frame_0001.png",
        "meshes/frame_0001.obj",
        "labels_uv/frame_0001.png",
    ] {
        let x = std::fs::read(a.path().join(rel)).expect("read");
        let y = std::fs::read(b.path().join(rel)).expect("read");
        assert!(!x.is_empty() && x == y, "{rel} differs between runs");
    }
}

#[test]
fn images_are_lit_and_shadowed_plausibly() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut params = tiny(false);
    params.frames = 1;
    params.image_size = 256;
    write_sample(dir.path(), &params, &no_progress).expect("write");
    let scene = Scene::open(dir.path()).expect("open");
    let img = scene.load_image(0, 0).expect("image");
    let lit: Vec<glam::Vec4> = img.data.iter().copied().filter(|v| v.w > 0.99).collect();
    let mean = lit.iter().map(|v| v.truncate()).sum::<Vec3>() / lit.len() as f32;
    // Dark clothes, lit from the front-left: mid-dark linear values, never clipped.
    assert!(
        mean.max_element() > 0.05 && mean.max_element() < 0.5,
        "{mean}"
    );
    let clipped = lit
        .iter()
        .filter(|v| v.truncate().max_element() > 0.999)
        .count();
    assert_eq!(clipped, 0);
    // Background is transparent black.
    assert!(
        img.data
            .iter()
            .all(|v| v.w > 0.0 || v.truncate() == Vec3::ZERO)
    );
}

#[test]
fn bad_parameters_are_rejected_and_cancel_stops() {
    let dir = tempfile::tempdir().expect("tempdir");
    for p in [
        SampleParams {
            frames: 0,
            ..tiny(false)
        },
        SampleParams {
            image_size: 0,
            ..tiny(false)
        },
        SampleParams {
            uv_size: 0,
            ..tiny(false)
        },
        SampleParams {
            fps: f64::NAN,
            ..tiny(false)
        },
        SampleParams {
            turn_degrees: f32::INFINITY,
            ..tiny(false)
        },
    ] {
        let e = write_sample(dir.path(), &p, &no_progress).expect_err("invalid");
        assert!(matches!(e, SampleError::Invalid(_)), "{e}");
    }
    let max = max_drift_scale(2);
    for drift in [0.0, -0.5, f32::NAN, f32::INFINITY, max * 1.001] {
        let p = SampleParams {
            drift,
            ..tiny(true)
        };
        let e = write_sample(dir.path(), &p, &no_progress).expect_err("invalid");
        assert!(
            matches!(e, SampleError::Drift { scale, frames: 2, .. } if scale.to_bits() == drift.to_bits()),
            "{e}"
        );
        assert!(e.to_string().contains("drift scale"), "{e}");
    }
    let cancel = AtomicBool::new(true);
    let e = write_sample_cancellable(dir.path(), &tiny(false), &no_progress, &cancel)
        .expect_err("cancelled");
    assert!(matches!(e, SampleError::Cancelled));
    // A file where the folder should be is reported with its path.
    let blocker = dir.path().join("blocked");
    std::fs::write(&blocker, b"x").expect("write");
    let e = write_sample(&blocker, &tiny(false), &no_progress).expect_err("not a folder");
    assert!(e.to_string().contains("blocked"), "{e}");
}

#[test]
fn cameras_form_rings() {
    let (cap, nov) = cameras(512).expect("cameras");
    assert_eq!(cap.len(), 8);
    assert_eq!(nov.len(), 8);
    for (k, c) in cap.iter().chain(&nov).enumerate() {
        let e = c.centre();
        assert!((Vec3::new(e.x, 0.0, e.z).length() - RING_RADIUS).abs() < 1e-4);
        assert!((e.y - RING_HEIGHT).abs() < 1e-5);
        let (u, v, _) = c.project(LOOK_AT).expect("in front");
        assert!(
            (u - 256.0).abs() < 1e-2 && (v - 256.0).abs() < 1e-2,
            "camera {k}"
        );
    }
    let a = cap[0].centre();
    let b = nov[0].centre();
    let angle = fvv_core::camera::view_angle(a, b, Vec3::new(0.0, RING_HEIGHT, 0.0));
    assert!((angle.to_degrees() - 22.5).abs() < 1e-3);
    assert!((capture_light().length() - 1.0).abs() < 1e-6);
    assert!((novel_light().length() - 1.0).abs() < 1e-6);
}
