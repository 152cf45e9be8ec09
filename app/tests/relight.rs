//! Relighting in the studio: the commands with undo and saving, the
//! estimate on the built-in sample against its exact truth, the detail
//! filter on a background job, re-shading without re-filtering, and the 3D
//! view's modes, checked on the texture it is handed.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use glam::Vec3;

use fvv_app::studio::{AppCommand, Command, StudioApp, ViewMode};
use fvv_core::project::{self, MaterialEntry, ProjectData, Settings, Slot, ViewState};
use fvv_core::relight::{Light, Lighting, MaterialParams};
use fvv_core::scene::Scene;

const UV: u32 = 128;
/// The sample's materials and their true i_s.
const TRUTH: [(u8, &str, f32); 5] = [
    (1, "skin", 0.08),
    (2, "hair", 0.10),
    (3, "shirt", 0.04),
    (4, "trousers", 0.02),
    (5, "shoes", 0.15),
];

/// A 2-frame sample and a project on it with the sample's five materials,
/// frame 0 labelled with the true labels (a keyframe). At 128² camera
/// images the highlights are too coarse for skin's i_s (it comes out a
/// third low); 256² resolves them.
fn setup(dir: &Path) -> PathBuf {
    let scene = dir.join("scene");
    let params = fvv_samples::SampleParams {
        frames: 2,
        image_size: 256,
        uv_size: UV,
        ..Default::default()
    };
    fvv_samples::write_sample(&scene, &params, &|_, _| {}).expect("sample");
    let truth = Scene::open(&scene)
        .expect("scene")
        .load_labels(0)
        .expect("labels")
        .expect("the sample has labels")
        .resampled_nearest(UV, UV);
    let proj = dir.join("scene.fvvproj");
    let data = ProjectData {
        relight: project::RelightSettings::for_uv_size(UV),
        scene: project::relative_scene_path(&proj, &scene),
        uv_size: UV,
        materials: TRUTH
            .iter()
            .map(|&(id, name, _)| MaterialEntry {
                id,
                name: name.into(),
                colour: fvv_core::labels::palette_colour(id),
                visible: true,
                locked: false,
            })
            .collect(),
        labels: [(0, (Arc::new(truth), true))].into_iter().collect(),
        confidence: Default::default(),
        settings: Settings::default(),
        view: ViewState::default(),
    };
    project::save(&proj, &data, Slot::Main).expect("project");
    proj
}

/// Processes frames until `done` holds (at most 120 s).
fn until(app: &mut StudioApp, what: &str, done: impl Fn(&StudioApp) -> bool) {
    let t = Instant::now();
    while !done(app) {
        assert!(
            t.elapsed() < Duration::from_secs(120),
            "{what}: {:?}",
            app.message()
        );
        app.process();
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn relight(app: &StudioApp) -> fvv_core::project::RelightSettings {
    app.document().expect("open").data.relight.clone()
}

/// Nothing is being computed and the view has its texture.
fn settled(app: &StudioApp) -> bool {
    !app.estimating() && !app.detail_running() && !app.shading() && app.view_texture().is_some()
}

#[test]
fn relight_commands_are_undone_and_saved() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path());
    let mut app = StudioApp::headless(Some(&proj));
    let skin = MaterialParams {
        kd: Vec3::new(0.5, 0.3, 0.2),
        is: 0.2,
        rho: 0.5,
    };
    app.push(Command::SetMaterialParams(1, skin));
    app.push(Command::EndGesture);
    app.push(Command::SetSigma(20.0));
    app.push(Command::EndGesture);
    let lights = Lighting {
        ambient: 0.2,
        diffuse: 0.8,
        lights: vec![Light {
            direction: Vec3::X,
            strength: 1.5,
        }],
    };
    app.push(Command::SetLighting(lights.clone()));
    app.process();
    let r = relight(&app);
    assert_eq!(
        (r.materials.get(&1), r.sigma, &r.lighting),
        (Some(&skin), 20.0, &lights)
    );
    // Three steps, undone one by one.
    app.push(Command::Undo);
    app.process();
    assert_eq!(relight(&app).lighting, Lighting::default());
    app.push(Command::Undo);
    app.process();
    assert_eq!(relight(&app).sigma, 8.0);
    app.push(Command::Undo);
    app.process();
    assert!(relight(&app).materials.is_empty());
    for _ in 0..3 {
        app.push(Command::Redo);
    }
    app.push(AppCommand::Save);
    app.process();
    until(&mut app, "save", |a| !a.saving());
    let saved = project::load(&proj, Slot::Main).expect("saved").relight;
    assert_eq!(saved, r);
    let reopened = StudioApp::headless(Some(&proj));
    assert_eq!(relight(&reopened), r, "what the studio opens again");
}

#[test]
fn the_estimate_finds_the_samples_specular_strengths_as_one_undo_step() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path());
    let mut app = StudioApp::headless(Some(&proj));
    app.push(AppCommand::Estimate);
    app.process();
    assert!(app.estimating(), "the estimate runs on its own thread");
    until(&mut app, "estimate", |a| {
        !a.estimating() && relight(a).capture.is_some()
    });
    let r = relight(&app);
    for (id, name, truth) in TRUTH {
        let got = r.materials.get(&id).map(|m| m.is);
        let got = got.unwrap_or_else(|| panic!("{name} was not estimated"));
        assert!(
            (got - truth).abs() <= 0.25 * truth,
            "{name}: i_s {got}, truth {truth}"
        );
    }
    // The scene names its capture strengths: they are used as given.
    let capture = r.capture.expect("capture strengths");
    assert!(capture.ambient > 0.0 && capture.diffuse > 0.0);
    app.push(Command::Undo);
    app.process();
    let undone = relight(&app);
    assert!(undone.materials.is_empty() && undone.capture.is_none());
}

#[test]
fn a_cutoff_change_filters_in_the_background_and_the_latest_request_wins() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path());
    let mut app = StudioApp::headless(Some(&proj));
    app.set_view_mode(ViewMode::Detail);
    // Without an estimate the detail map asks for one first.
    until(&mut app, "first detail map", |a| {
        a.detail_map().is_some() && settled(a)
    });
    let stats = app.relight_stats();
    assert_eq!(stats.estimates, 1, "the estimate ran once, by itself");
    let (first, sigma) = app.detail_map().expect("detail");
    assert_eq!(sigma, 8.0);
    app.push(Command::SetSigma(2.0));
    app.process();
    // The frame returned with the filter still running: the old map stays.
    assert!(app.detail_running());
    assert_eq!(app.detail_map().map(|d| d.1), Some(8.0));
    // A newer request while it runs: only its result may land.
    app.push(Command::SetSigma(3.0));
    app.process();
    until(&mut app, "new detail map", |a| {
        a.detail_map().is_some_and(|d| d.1 == 3.0) && !a.detail_running()
    });
    let after = app.relight_stats();
    assert_eq!(
        after.details_landed,
        stats.details_landed + 1,
        "σ = 2 never landed"
    );
    let (second, _) = app.detail_map().expect("detail");
    let diff: f32 = first
        .iter()
        .zip(second.iter())
        .map(|(a, b)| (*a - *b).abs().element_sum())
        .sum();
    assert!(diff > 1.0, "a smaller cutoff keeps less detail ({diff})");
    assert_eq!(after.estimates, 1, "σ alone needs no new estimate");
}

#[test]
fn moving_the_light_reshades_without_refiltering() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path());
    let mut app = StudioApp::headless(Some(&proj));
    app.set_view_mode(ViewMode::Relit);
    until(&mut app, "relit", settled);
    let before = app.relight_stats();
    let lit = app.view_texture().expect("relit");
    assert!(before.shades >= 1 && before.details_landed == 1);
    let mut l = relight(&app).lighting;
    l.lights[0].direction = Vec3::new(-1.0, 0.2, 0.3);
    app.push(Command::SetLighting(l));
    app.process();
    until(&mut app, "re-shade", |a| {
        a.relight_stats().shades > before.shades && settled(a)
    });
    let moved = app.relight_stats();
    let relit = app.view_texture().expect("relit");
    assert_ne!(lit.as_raw(), relit.as_raw(), "the light moved");
    assert_eq!(moved.detail_runs, before.detail_runs, "no filter ran");
    assert_eq!(moved.shadow_builds, before.shadow_builds + 1);
    // A material's i_s: re-shaded with the same shadow maps, no filter.
    let mut skin = relight(&app).materials[&1];
    skin.is = 0.6;
    app.push(Command::SetMaterialParams(1, skin));
    app.process();
    until(&mut app, "re-shade", |a| {
        a.relight_stats().shades > moved.shades && settled(a)
    });
    let shiny = app.relight_stats();
    assert_eq!(shiny.detail_runs, before.detail_runs);
    assert_eq!(shiny.shadow_builds, moved.shadow_builds);
    assert_ne!(app.view_texture().expect("relit").as_raw(), relit.as_raw());
}

/// The app in a window without wgpu, driven through its labels.
fn harness(project: &Path) -> Harness<'static, StudioApp> {
    let p = project.to_path_buf();
    let mut h = Harness::builder()
        .with_size(egui::Vec2::new(1400.0, 800.0))
        .build_eframe(move |cc| StudioApp::new(cc, Some(&p)));
    step_until(&mut h, "layers", StudioApp::layers_ready);
    h
}

fn step_until(h: &mut Harness<'_, StudioApp>, what: &str, done: impl Fn(&StudioApp) -> bool) {
    let t = Instant::now();
    while !done(h.state()) {
        assert!(
            t.elapsed() < Duration::from_secs(120),
            "{what}: {:?}",
            h.state().message()
        );
        h.step();
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A labelled texel of frame 0 and its material.
fn labelled_texel(app: &StudioApp) -> (usize, u8) {
    let labels = app
        .document()
        .and_then(|d| d.current_labels())
        .expect("labels");
    let i = labels.ids.iter().position(|&v| v == 3).expect("shirt");
    (i, 3)
}

#[test]
fn the_mode_selector_and_the_light_gizmo_change_what_the_view_shows() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path());
    let mut h = harness(&proj);
    let (i, id) = labelled_texel(h.state());
    let px = |img: &image::RgbaImage| {
        let p = img.as_raw();
        [p[4 * i], p[4 * i + 1], p[4 * i + 2], p[4 * i + 3]]
    };
    let captured = h.state().view_texture().expect("overlay");

    h.get_by_label("Material map").click();
    step_until(&mut h, "material map", |a| {
        a.view_mode() == ViewMode::Materials && a.view_texture().is_some()
    });
    let c = fvv_core::labels::palette_colour(id);
    assert_eq!(
        px(&h.state().view_texture().expect("map")),
        [c[0], c[1], c[2], 255]
    );

    h.get_by_label("Detail map").click();
    step_until(&mut h, "detail map", |a| {
        a.detail_map().is_some() && settled(a)
    });
    let detail = h.state().view_texture().expect("detail");
    let (k_d, _) = h.state().detail_map().expect("detail");
    let want = |v: f32| ((0.5 + 2.0 * v).clamp(0.0, 1.0) * 255.0).round() as u8;
    let d = k_d[i];
    assert_eq!(px(&detail), [want(d.x), want(d.y), want(d.z), 255]);

    h.get_by_label("Relit").click();
    step_until(&mut h, "relit", |a| {
        a.relight_stats().shades > 0 && settled(a)
    });
    let relit = h.state().view_texture().expect("relit");
    assert_ne!(relit.as_raw(), detail.as_raw());
    assert_eq!(px(&relit)[3], 255);

    // Dragging on the gizmo from its centre to its right edge puts the
    // light to the right of the view, in one undo step.
    let gizmo = h.get_by_label("Light direction").rect();
    let (a, b) = (gizmo.center(), gizmo.right_center() - egui::vec2(6.0, 0.0));
    h.hover_at(a);
    h.step();
    h.drag_at(a);
    h.step();
    for k in 1..=4 {
        h.hover_at(a + (b - a) * (k as f32 / 4.0));
        h.step();
    }
    h.drop_at(b);
    h.step();
    let l = relight(h.state()).lighting.lights[0].direction;
    let right = Vec3::Y.cross(Vec3::new(0.5f32.sin(), 0.0, 0.5f32.cos()));
    assert!(l.dot(right.normalize()) > 0.9, "light {l}");
    step_until(&mut h, "re-shade", |a| {
        a.relight_stats().shades > 1 && settled(a)
    });
    assert_ne!(
        h.state().view_texture().expect("relit").as_raw(),
        relit.as_raw()
    );
    h.state_mut().push(Command::Undo);
    h.run_steps(2);
    assert_eq!(relight(h.state()).lighting, Lighting::default());

    h.get_by_label("Captured").click();
    h.run_steps(2);
    assert_eq!(h.state().view_mode(), ViewMode::Captured);
    assert_eq!(
        h.state().view_texture().expect("overlay").as_raw(),
        captured.as_raw()
    );
}

/// The *As played* mode asks for the frame's λ layers at the project's UV
/// size, as a layered export writes them, on a background job; while the
/// next frame's are built the view keeps the last frame's.
#[test]
fn the_played_view_gets_the_layers_a_layered_export_writes() {
    let dir = tempfile::tempdir().expect("tempdir");
    let proj = setup(dir.path());
    let mut app = StudioApp::headless(Some(&proj));
    app.set_view_mode(ViewMode::Played);
    until(&mut app, "frame 0 played", |a| a.played_frame().is_some());
    let seq = fvv_core::sequence::Sequence::open(
        &dir.path().join("scene"),
        fvv_core::sequence::SequenceParams::default(),
    )
    .expect("sequence");
    let export = fvv_app::studio::layered_params(&app.document().expect("open").data);
    assert_eq!((export.uv_size, export.layers), (UV, 4));
    let check = |app: &StudioApp, frame: usize| {
        let f = app.played_frame().expect("a frame");
        assert_eq!(f.frame, frame);
        let want = seq.layer_stack(frame, UV, 4).expect("layers");
        assert_eq!(f.stack.size, UV);
        assert_eq!(f.stack.layers.len(), 4);
        assert!(
            f.stack.layers == want.layers,
            "frame {frame}: the layers a layered export builds"
        );
        assert_eq!(f.positions, seq.positions(frame).expect("positions"));
    };
    check(&app, 0);
    app.push(Command::SetFrame(1));
    app.process();
    // The job has only just started: the view still has frame 0's.
    check(&app, 0);
    until(&mut app, "frame 1 played", |a| {
        a.played_frame().is_some_and(|f| f.frame == 1)
    });
    check(&app, 1);
    // Other modes build nothing for the played view.
    app.set_view_mode(ViewMode::Captured);
    app.push(Command::SetFrame(0));
    for _ in 0..20 {
        app.process();
        std::thread::sleep(Duration::from_millis(2));
    }
    check(&app, 1);
}
