//! The studio's commands and jobs without a window: `StudioApp::headless`
//! carries out what the panels would push, and `process` is one frame's
//! work. Saves, propagation runs and their checks are tested here on the
//! state they leave.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use fvv_app::studio::{AppCommand, Command, StudioApp};
use fvv_core::labels::LabelMap;
use fvv_core::project::{self, MaterialEntry, ProjectData, Settings, Slot, ViewState};

const UV: u32 = 64;

/// A 4-frame sample and a project on it with one material; with `painted`,
/// frame 0 is a keyframe with the left half painted.
fn setup(dir: &Path, painted: bool) -> PathBuf {
    let scene = dir.join("scene");
    let params = fvv_samples::SampleParams {
        frames: 4,
        image_size: 96,
        uv_size: UV,
        ..Default::default()
    };
    fvv_samples::write_sample(&scene, &params, &|_, _| {}).expect("sample");
    let proj = dir.join("scene.fvvproj");
    let mut labels = std::collections::BTreeMap::new();
    if painted {
        let mut m = LabelMap::new(UV, UV);
        for (i, v) in m.ids.iter_mut().enumerate() {
            if (i as u32 % UV) < UV / 2 {
                *v = 1;
            }
        }
        labels.insert(0, (Arc::new(m), true));
    }
    let data = ProjectData {
        relight: Default::default(),
        scene: project::relative_scene_path(&proj, &scene),
        uv_size: UV,
        materials: vec![MaterialEntry {
            id: 1,
            name: "skin".into(),
            colour: [200, 150, 120],
            visible: true,
            locked: false,
        }],
        labels,
        confidence: Default::default(),
        settings: Settings::default(),
        view: ViewState::default(),
    };
    project::save(&proj, &data, Slot::Main).expect("project");
    proj
}

/// Processes frames until `done` holds (at most 60 s).
fn until(app: &mut StudioApp, what: &str, done: impl Fn(&StudioApp) -> bool) {
    let t = Instant::now();
    while !done(app) {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "{what}: {:?}",
            app.message()
        );
        app.process();
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn paint_dab(app: &mut StudioApp, x: f32) {
    app.push(Command::StrokeBegin(
        fvv_app::studio::Tool::Brush,
        glam::Vec2::new(x, 10.0),
    ));
    app.push(Command::StrokeEnd);
    app.process();
}

#[test]
fn save_runs_in_the_background_and_keeps_later_edits_unsaved() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path(), false);
    let mut app = StudioApp::headless(Some(&proj));
    until(&mut app, "layers", StudioApp::layers_done);
    paint_dab(&mut app, 10.0);
    let painted = app
        .document()
        .and_then(|d| d.current_labels())
        .cloned()
        .expect("painted");
    app.push(AppCommand::Save);
    app.process();
    assert!(app.saving(), "the save runs on its own thread");
    // An edit while the save runs: not in the save, and still unsaved after.
    paint_dab(&mut app, 40.0);
    until(&mut app, "save", |a| !a.saving());
    assert!(
        app.document().expect("open").is_dirty(),
        "the later stroke is unsaved"
    );
    let first = project::load(&proj, Slot::Main).expect("saved");
    assert_eq!(
        &*first.labels[&0].0, &painted,
        "the save holds the first stroke"
    );
    // Two saves asked for at once: the second follows the first, and the
    // project ends clean with both strokes on disk.
    app.push(AppCommand::Save);
    app.push(AppCommand::Save);
    app.process();
    until(&mut app, "saves", |a| !a.saving());
    assert!(!app.document().expect("open").is_dirty());
    let second = project::load(&proj, Slot::Main).expect("saved");
    assert_eq!(
        Some(&*second.labels[&0].0),
        app.document().and_then(|d| d.current_labels()),
        "the last save holds both strokes"
    );
    assert_ne!(&*second.labels[&0].0, &painted);
    assert!(app.message().unwrap_or_default().starts_with("Saved"));
}

#[test]
fn propagation_checks_run_and_cancel() {
    let tmp = tempfile::tempdir().expect("tempdir");
    // Without a keyframe: a message, no run.
    let bare = setup(&tmp.path().join("bare"), false);
    let mut app = StudioApp::headless(Some(&bare));
    app.push(AppCommand::Propagate(None));
    app.process();
    assert!(!app.propagating());
    assert!(
        app.message().unwrap_or_default().contains("No keyframe"),
        "{:?}",
        app.message()
    );

    // With one: a run lands every frame as one undo step.
    let proj = setup(&tmp.path().join("painted"), true);
    let mut app = StudioApp::headless(Some(&proj));
    until(&mut app, "layers", StudioApp::layers_done);
    app.push(AppCommand::Propagate(None));
    app.process();
    assert!(app.propagating());
    until(&mut app, "propagation", |a| !a.propagating());
    let doc = app.document().expect("open");
    assert_eq!(doc.data.labels.len(), 4, "{:?}", app.message());
    assert!(doc.can_undo());
    for f in 1..4 {
        let (m, key) = &doc.data.labels[&f];
        assert!(!key, "propagated frames are no keyframes");
        assert!(m.ids.contains(&1), "frame {f} has the material");
        assert!(doc.data.confidence.contains_key(&f));
    }
    app.push(Command::Undo);
    app.process();
    assert_eq!(app.document().expect("open").data.labels.len(), 1);

    // Cancelled straight away: the document is unchanged.
    let before = app.document().expect("open").data.clone();
    app.push(AppCommand::Propagate(None));
    app.push(AppCommand::CancelPropagation);
    app.process();
    until(&mut app, "cancel", |a| !a.propagating());
    assert_eq!(app.document().expect("open").data, before);
    assert!(
        app.message().unwrap_or_default().contains("cancelled"),
        "{:?}",
        app.message()
    );
}

#[test]
fn messages_go_stale_and_deleting_a_material_says_what_it_frees() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path(), true);
    let mut app = StudioApp::headless(Some(&proj));
    until(&mut app, "layers", StudioApp::layers_done);
    // Deleting a painted material says what it frees.
    app.push(Command::Delete(1));
    app.process();
    let msg = app.message().unwrap_or_default().to_string();
    let painted = (UV * UV / 2) as usize;
    assert!(
        msg.contains(&format!("{painted} painted texels on 1 frame")),
        "{msg}"
    );
    assert!(
        app.document().expect("open").data.labels[&0]
            .0
            .ids
            .iter()
            .all(|&v| v == 0)
    );
    app.push(Command::Undo);
    app.process();
    let doc = app.document().expect("open");
    assert_eq!(doc.data.materials.len(), 1);
    assert_eq!(
        doc.data.labels[&0]
            .0
            .ids
            .iter()
            .filter(|&&v| v == 1)
            .count(),
        painted,
        "undo restores every texel"
    );
    assert_eq!(app.message(), None, "the undo made the notice stale");
    // Painting with no material selected is refused; adding one answers it.
    app.push(Command::Delete(1));
    app.push(Command::StrokeBegin(
        fvv_app::studio::Tool::Brush,
        glam::Vec2::new(5.0, 5.0),
    ));
    app.process();
    assert!(
        app.message().unwrap_or_default().contains("add a material"),
        "{:?}",
        app.message()
    );
    app.push(Command::AddMaterial);
    app.process();
    assert_eq!(app.message(), None);
}

#[test]
fn the_layer_cache_is_written_on_open_and_can_be_cleared() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path(), false);
    let cache = proj.join("cache/layers");
    let mut app = StudioApp::headless(Some(&proj));
    until(&mut app, "layers", StudioApp::layers_done);
    let manifest = cache.join(format!("uv{UV}-l1/layers.json"));
    assert!(
        manifest.exists(),
        "the top layers are cached as they are built"
    );
    app.push(AppCommand::ClearLayerCache);
    app.process();
    assert!(!cache.exists());
    assert!(
        app.message()
            .unwrap_or_default()
            .starts_with("Cleared the layer cache"),
        "{:?}",
        app.message()
    );
    // A reopened project builds and caches them again.
    let mut app = StudioApp::headless(Some(&proj));
    until(&mut app, "layers", StudioApp::layers_done);
    assert!(manifest.exists());
}

#[test]
fn a_project_with_a_damaged_label_map_opens_with_that_frame_marked() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path(), true);
    // Frame 2 gets labels too, then its file is corrupted.
    let mut data = project::load(&proj, Slot::Main).expect("load");
    let map = data.labels[&0].0.clone();
    data.labels.insert(2, (map, true));
    project::save(&proj, &data, Slot::Main).expect("save");
    let file = std::fs::read_dir(proj.join("labels"))
        .expect("labels")
        .flatten()
        .map(|e| e.path())
        .find(|p| p.to_string_lossy().contains("frame_0002"))
        .expect("frame 2's file");
    std::fs::write(&file, b"\x89PNG garbage").expect("corrupt");
    let mut app = StudioApp::headless(Some(&proj));
    let doc = app.document().expect("the project opens");
    assert!(doc.data.labels.contains_key(&0), "frame 0 is intact");
    assert!(!doc.data.labels.contains_key(&2));
    assert!(doc.damaged.contains_key(&2));
    let msg = app.message().unwrap_or_default().to_string();
    assert!(
        msg.contains("frame 2") && msg.contains("could not be read"),
        "{msg}"
    );
    assert!(proj.join("damaged").read_dir().expect("kept").count() == 1);
    // Propagation fills the other frames and leaves the damaged one alone.
    until(&mut app, "layers", StudioApp::layers_done);
    app.push(AppCommand::Propagate(None));
    app.process();
    until(&mut app, "propagation", |a| !a.propagating());
    let doc = app.document().expect("open");
    assert!(doc.data.labels.contains_key(&1) && doc.data.labels.contains_key(&3));
    assert!(!doc.data.labels.contains_key(&2), "{:?}", app.message());
    // Painting it (in the unpainted right half) answers the damage.
    app.push(Command::SetFrame(2));
    app.push(Command::StrokeBegin(
        fvv_app::studio::Tool::Brush,
        glam::Vec2::new(50.0, 8.0),
    ));
    app.push(Command::StrokeEnd);
    app.process();
    let doc = app.document().expect("open");
    assert!(doc.damaged.is_empty());
    assert!(doc.data.labels.contains_key(&2));
}

#[test]
fn a_project_whose_scene_moved_is_pointed_at_its_new_place() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path(), true);
    let moved = tmp.path().join("elsewhere/take1");
    std::fs::create_dir_all(moved.parent().expect("parent")).expect("mkdir");
    std::fs::rename(tmp.path().join("scene"), &moved).expect("move the scene");
    let mut app = StudioApp::headless(Some(&proj));
    assert!(app.document().is_none());
    assert!(app.asks_for_scene(), "{:?}", app.message());
    assert!(app.message().unwrap_or_default().contains("scene"));
    app.push(AppCommand::Relocate(moved.clone()));
    app.process();
    let doc = app.document().expect("open on the new scene");
    assert!(doc.is_dirty(), "the new place is a change to save");
    assert_eq!(doc.data.labels.len(), 1, "the labels came along");
    assert!(!app.asks_for_scene());
    app.push(AppCommand::Save);
    app.process();
    until(&mut app, "save", |a| !a.saving());
    let saved = project::load(&proj, Slot::Main).expect("saved");
    assert_eq!(
        project::resolve_scene_path(&proj, &saved.scene)
            .canonicalize()
            .expect("exists"),
        moved.canonicalize().expect("exists")
    );
    // Reopened as it is now, it finds its scene.
    let app = StudioApp::headless(Some(&proj));
    assert!(app.document().is_some(), "{:?}", app.message());
}

#[test]
fn iou_is_not_plotted_when_material_ids_do_not_match_the_truth() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path(), true);
    // Renumber the artist's material to 9, which the sample's truth lacks.
    let mut data = project::load(&proj, Slot::Main).expect("load");
    data.materials[0].id = 9;
    let mut map = LabelMap::clone(&data.labels[&0].0);
    for v in &mut map.ids {
        if *v == 1 {
            *v = 9;
        }
    }
    data.labels.insert(0, (Arc::new(map), true));
    project::save(&proj, &data, Slot::Main).expect("save");
    let mut app = StudioApp::headless(Some(&proj));
    until(&mut app, "layers", StudioApp::layers_done);
    app.push(AppCommand::Propagate(None));
    app.process();
    until(&mut app, "propagation", |a| !a.propagating());
    let msg = app.message().unwrap_or_default().to_string();
    assert!(msg.contains("No IoU is plotted"), "{msg}");
    assert!(msg.contains("this project 9"), "{msg}");
    assert!(app.document().expect("open").truth_iou.is_empty());
    // With matching ids the same run is scored.
    let proj = setup(&tmp.path().join("matching"), true);
    let mut app = StudioApp::headless(Some(&proj));
    until(&mut app, "layers", StudioApp::layers_done);
    app.push(AppCommand::Propagate(None));
    app.process();
    until(&mut app, "propagation", |a| !a.propagating());
    assert_eq!(
        app.document().expect("open").truth_iou.len(),
        4,
        "every frame scored"
    );
}

#[test]
fn save_as_moves_the_project_and_open_keeps_unsaved_work() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path(), true);
    let before = std::fs::read(proj.join("project.json")).expect("read");
    let mut app = StudioApp::headless(Some(&proj));
    until(&mut app, "layers", StudioApp::layers_done);
    paint_dab(&mut app, 50.0);
    let painted = app
        .document()
        .and_then(|d| d.current_labels())
        .cloned()
        .expect("painted");
    // Refused into a folder that holds a project already.
    app.push(AppCommand::SaveAs(proj.clone()));
    app.process();
    assert!(!app.saving());
    assert!(app.message().unwrap_or_default().contains("already holds"));
    let copy = tmp.path().join("copies/take2.fvvproj");
    app.push(AppCommand::SaveAs(copy.clone()));
    app.process();
    until(&mut app, "save as", |a| !a.saving());
    let doc = app.document().expect("open");
    assert_eq!(doc.project_dir, copy);
    assert!(!doc.is_dirty());
    let saved = project::load(&copy, Slot::Main).expect("the copy loads");
    assert_eq!(&*saved.labels[&0].0, &painted);
    assert!(
        project::resolve_scene_path(&copy, &saved.scene)
            .join("scene.json")
            .exists(),
        "the copy finds the scene: {}",
        saved.scene
    );
    assert_eq!(
        std::fs::read(proj.join("project.json")).expect("read"),
        before,
        "the old project is untouched"
    );
    // Opening another project with unsaved changes keeps them recoverable.
    paint_dab(&mut app, 60.0);
    let dirty = app
        .document()
        .and_then(|d| d.current_labels())
        .cloned()
        .expect("painted");
    app.push(AppCommand::Open(proj.clone()));
    app.process();
    assert_eq!(app.document().expect("open").project_dir, proj);
    let rec = project::load(&copy, Slot::Recovery).expect("recovery written");
    assert_eq!(&*rec.labels[&0].0, &dirty);
    assert!(project::recovery_available(&copy).is_some());
}

#[test]
fn a_damaged_autosave_restores_its_intact_frames() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path(), true);
    // An autosave holding frames 0 and 3; frame 3's file is then corrupted.
    let mut rec = project::load(&proj, Slot::Main).expect("load");
    let map = rec.labels[&0].0.clone();
    rec.labels.insert(3, (map, true));
    project::save(&proj, &rec, Slot::Recovery).expect("autosave");
    let bad = std::fs::read_dir(proj.join("recovery"))
        .expect("recovery folder")
        .flatten()
        .map(|e| e.path())
        .find(|p| p.to_string_lossy().contains("frame_0003"))
        .expect("frame 3's file");
    std::fs::write(&bad, b"garbage").expect("corrupt");
    let mut app = StudioApp::headless(Some(&proj));
    app.push(AppCommand::RestoreRecovery);
    app.process();
    let doc = app.document().expect("open");
    assert!(doc.is_dirty(), "restored work is unsaved");
    assert!(
        doc.data.labels.contains_key(&0),
        "the intact frame is restored"
    );
    assert!(!doc.data.labels.contains_key(&3));
    assert!(doc.damaged.contains_key(&3));
    assert!(
        app.message().unwrap_or_default().contains("frame 3"),
        "{:?}",
        app.message()
    );
}

#[test]
fn export_writes_a_package_in_the_background_and_cancel_leaves_nothing() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path(), true);
    let mut app = StudioApp::headless(Some(&proj));
    until(&mut app, "open", |a| a.document().is_some());
    // No extension: the package's is added.
    let out = tmp.path().join("take");
    app.push(AppCommand::Export(out.clone()));
    app.process();
    assert!(app.exporting());
    until(&mut app, "export", |a| !a.exporting());
    let pkg_path = out.with_extension("fvvpkg");
    let message = app.message().unwrap_or_default().to_string();
    assert!(message.starts_with("Exported"), "{message}");
    let mut pkg = fvv_package::Package::open(&pkg_path).expect("a complete package");
    assert_eq!(pkg.manifest().frame_count, 4);
    assert_eq!(pkg.manifest().texture_size, UV);
    pkg.verify().expect("every chunk verifies");

    // Cancelled at once: the job stops at its next frame and removes its
    // partial file; no package appears.
    let other = tmp.path().join("cancelled.fvvpkg");
    app.push(AppCommand::Export(other.clone()));
    app.push(AppCommand::CancelExport);
    app.process();
    until(&mut app, "cancel", |a| !a.exporting());
    let message = app.message().unwrap_or_default().to_string();
    assert!(message.contains("cancelled"), "{message}");
    assert!(!other.exists());
    assert!(!fvv_package::container::partial_path(&other).exists());
}

#[test]
fn a_relit_export_needs_labels_on_every_frame_and_carries_the_tuning() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path(), true);
    let mut app = StudioApp::headless(Some(&proj));
    until(&mut app, "open", |a| a.document().is_some());
    // Frames 1..3 have no labels: the relit part cannot be made.
    app.set_export_kind(fvv_app::studio::jobs::ExportKind::Relit);
    let out = tmp.path().join("relit.fvvpkg");
    app.push(AppCommand::Export(out.clone()));
    app.process();
    until(&mut app, "export", |a| !a.exporting());
    let message = app.message().unwrap_or_default().to_string();
    assert!(message.starts_with("Export failed"), "{message}");
    assert!(!out.exists());

    // Labels on every frame and a tuned material: both modes in one file.
    let mut data = project::load(&proj, Slot::Main).expect("project");
    let map = data.labels[&0].0.clone();
    for f in 1..4 {
        data.labels.insert(f, (map.clone(), false));
    }
    let tuned = fvv_core::relight::MaterialParams {
        kd: glam::Vec3::new(0.8, 0.3, 0.1),
        is: 0.2,
        rho: 0.5,
    };
    data.relight.materials.insert(1, tuned);
    project::save(&proj, &data, Slot::Main).expect("save");
    let mut app = StudioApp::headless(Some(&proj));
    until(&mut app, "open", |a| a.document().is_some());
    app.set_export_kind(fvv_app::studio::jobs::ExportKind::Both);
    app.push(AppCommand::Export(out.clone()));
    app.process();
    until(&mut app, "export", |a| !a.exporting());
    let message = app.message().unwrap_or_default().to_string();
    assert!(message.starts_with("Exported"), "{message}");
    let m = fvv_package::Package::open(&out)
        .expect("package")
        .manifest()
        .clone();
    assert!(m.modes.layered && m.modes.relit);
    let mat = m.materials.iter().find(|x| x.id == 1).expect("material 1");
    assert_eq!((mat.kd, mat.i_s, mat.rho), (tuned.kd, tuned.is, tuned.rho));
}
