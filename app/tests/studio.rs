//! The studio driven through its accessible labels, as an artist would:
//! materials, a brush stroke, a flood fill, undo and redo, save and
//! reopen. Every step asserts on the label map's texels.

use std::path::Path;
use std::time::Duration;

use egui::{Key, Modifiers, Pos2};
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use glam::Vec2;

use fvv_app::studio::StudioApp;
use fvv_core::labels::LabelMap;
use fvv_core::project::{self, ProjectData, Settings, Slot, ViewState};

const UV: u32 = 128;

/// One harness helper for every test: the app on a project, without wgpu.
fn harness(project: &Path) -> Harness<'static, StudioApp> {
    let p = project.to_path_buf();
    let mut h = Harness::builder()
        .with_size(egui::Vec2::new(1200.0, 800.0))
        .build_eframe(move |cc| StudioApp::new(cc, Some(&p)));
    // Layers build on a worker thread; wait for the current frame's.
    for _ in 0..1500 {
        h.step();
        if h.state().layers_ready() {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(
        h.state().layers_ready(),
        "layers were not built: {:?}",
        h.state().message()
    );
    h.run_steps(3);
    h
}

fn labels(h: &Harness<'_, StudioApp>) -> LabelMap {
    h.state()
        .document()
        .and_then(|d| d.current_labels())
        .cloned()
        .unwrap_or_else(|| LabelMap::new(UV, UV))
}

fn screen(h: &Harness<'_, StudioApp>, x: f32, y: f32) -> Pos2 {
    h.state().canvas().to_screen(Vec2::new(x, y))
}

fn at(m: &LabelMap, x: u32, y: u32) -> u8 {
    m.ids[(y * m.width + x) as usize]
}

/// A scene and a fresh project on it with a small UV size.
fn setup(dir: &Path) -> std::path::PathBuf {
    let scene = dir.join("scene");
    let params = fvv_samples::SampleParams {
        frames: 2,
        image_size: 128,
        uv_size: 64,
        ..Default::default()
    };
    fvv_samples::write_sample(&scene, &params, &|_, _| {}).expect("sample");
    let proj = dir.join("scene.fvvproj");
    let data = ProjectData {
        scene: project::relative_scene_path(&proj, &scene),
        uv_size: UV,
        materials: Vec::new(),
        labels: Default::default(),
        settings: Settings::default(),
        view: ViewState::default(),
    };
    project::save(&proj, &data, Slot::Main).expect("project");
    proj
}

#[test]
fn paint_fill_undo_redo_save_reopen() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path());
    let mut h = harness(&proj);

    // Two materials.
    h.get_by_label("Add material").click();
    h.run_steps(2);
    h.get_by_label("Add material").click();
    h.run_steps(2);
    let doc = h.state().document().expect("open");
    assert_eq!(
        doc.data.materials.iter().map(|m| m.id).collect::<Vec<_>>(),
        vec![1, 2]
    );
    assert_eq!(doc.selected, Some(2));

    // A brush stroke with material 2 along row 64, from x 20 to 100.
    h.get_by_label("Brush").click();
    h.run_steps(1);
    let (a, b) = (screen(&h, 20.0, 64.0), screen(&h, 100.0, 64.0));
    h.hover_at(a);
    h.step();
    h.drag_at(a);
    h.step();
    for k in 1..=8 {
        h.hover_at(a + (b - a) * (k as f32 / 8.0));
        h.step();
    }
    h.drop_at(b);
    h.run_steps(2);
    let painted = labels(&h);
    let r = h
        .state()
        .document()
        .expect("open")
        .data
        .settings
        .brush_radius;
    for x in (22..98).step_by(8) {
        assert_eq!(at(&painted, x, 64), 2, "texel ({x}, 64) is painted");
    }
    assert_eq!(
        at(&painted, 60, 64 + r as u32 + 3),
        0,
        "outside the radius stays unlabelled"
    );
    assert!(painted.ids.iter().all(|&v| v == 0 || v == 2));

    // Flood fill with material 1 from a texel the stroke did not touch.
    h.get_by_label("material 1").click();
    h.get_by_label("Fill").click();
    h.run_steps(1);
    let guide_seed = (64u32, 20u32);
    let s = screen(&h, guide_seed.0 as f32 + 0.5, guide_seed.1 as f32 + 0.5);
    h.hover_at(s);
    h.step();
    h.drag_at(s);
    h.step();
    h.drop_at(s);
    h.run_steps(2);
    let filled = labels(&h);
    let changed = filled
        .ids
        .iter()
        .zip(&painted.ids)
        .filter(|(a, b)| a != b)
        .count();
    assert!(changed > 0, "the fill changed texels");
    assert!(
        filled
            .ids
            .iter()
            .zip(&painted.ids)
            .all(|(f, p)| f == p || *f == 1),
        "the fill only writes material 1"
    );

    // Undo restores the exact bytes; redo reapplies them.
    h.key_press_modifiers(Modifiers::COMMAND, Key::Z);
    h.run_steps(2);
    assert_eq!(labels(&h), painted);
    h.key_press_modifiers(Modifiers::COMMAND | Modifiers::SHIFT, Key::Z);
    h.run_steps(2);
    assert_eq!(labels(&h), filled);
    h.key_press_modifiers(Modifiers::COMMAND, Key::Z);
    h.key_press_modifiers(Modifiers::COMMAND, Key::Z);
    h.run_steps(2);
    assert_eq!(labels(&h), LabelMap::new(UV, UV), "both steps undone");
    h.get_by_label("Redo").click();
    h.run_steps(1);
    h.get_by_label("Redo").click();
    h.run_steps(2);
    assert_eq!(labels(&h), filled);

    // Save with Ctrl+S, then reopen in a fresh app.
    h.key_press_modifiers(Modifiers::COMMAND, Key::S);
    h.run_steps(2);
    assert!(
        !h.state().document().expect("open").is_dirty(),
        "{:?}",
        h.state().message()
    );
    let on_disk = project::load(&proj, Slot::Main).expect("saved project loads");
    assert_eq!(on_disk.labels.get(&0).map(|(m, _)| m), Some(&filled));
    drop(h);
    let h2 = harness(&proj);
    let doc = h2.state().document().expect("reopened");
    assert_eq!(
        doc.data
            .materials
            .iter()
            .map(|m| m.name.as_str())
            .collect::<Vec<_>>(),
        vec!["material 1", "material 2"]
    );
    assert_eq!(doc.current_labels(), Some(&filled));
}

#[test]
fn locked_material_is_not_painted_over() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path());
    let mut h = harness(&proj);
    h.get_by_label("Add material").click();
    h.run_steps(2);
    // Paint material 1, lock it, then erase across it: nothing changes.
    let (a, b) = (screen(&h, 30.0, 40.0), screen(&h, 90.0, 40.0));
    for (tool, expect_change) in [("Brush", true), ("Eraser", false)] {
        h.get_by_label(tool).click();
        h.run_steps(1);
        let before = labels(&h);
        h.hover_at(a);
        h.step();
        h.drag_at(a);
        h.step();
        h.hover_at(b);
        h.step();
        h.drop_at(b);
        h.run_steps(2);
        assert_eq!(labels(&h) != before, expect_change, "{tool}");
        if tool == "Brush" {
            h.get_by_label("Locked").click();
            h.run_steps(2);
            assert!(h.state().document().expect("open").data.materials[0].locked);
        }
    }
}

#[test]
fn newer_project_version_is_refused_with_a_message() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path());
    let path = proj.join("project.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("read")).expect("json");
    v["version"] = 99.into();
    std::fs::write(&path, v.to_string()).expect("write");
    let p = proj.clone();
    let mut h = Harness::builder().build_eframe(move |cc| StudioApp::new(cc, Some(&p)));
    h.run_steps(2);
    assert!(h.state().document().is_none());
    let msg = h.state().message().expect("a message").to_string();
    assert!(msg.contains("99"), "{msg}");
    // The file the artist had is untouched.
    assert!(std::fs::read_to_string(&path).expect("read").contains("99"));
}

#[test]
fn autosaved_work_is_offered_back_after_a_crash() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path());
    // What an autosave before a crash left behind: one material and painted texels.
    let mut data = project::load(&proj, Slot::Main).expect("project");
    data.materials.push(project::MaterialEntry {
        id: 1,
        name: "skin".into(),
        colour: [250, 180, 140],
        visible: true,
        locked: false,
    });
    let mut map = LabelMap::new(UV, UV);
    for v in &mut map.ids[100..400] {
        *v = 1;
    }
    data.labels.insert(0, (map.clone(), true));
    project::save(&proj, &data, Slot::Recovery).expect("recovery");
    assert!(project::recovery_available(&proj).is_some());

    let mut h = harness(&proj);
    assert!(
        h.state()
            .document()
            .expect("open")
            .data
            .materials
            .is_empty(),
        "the saved project opens first"
    );
    h.get_by_label("Restore").click();
    for _ in 0..300 {
        h.step();
        if h.state().layers_ready()
            && h.state()
                .document()
                .is_some_and(|d| !d.data.materials.is_empty())
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let doc = h.state().document().expect("open");
    assert_eq!(doc.data.materials.len(), 1);
    assert_eq!(doc.current_labels(), Some(&map));
    assert!(doc.is_dirty(), "restored work still needs a save");
    // Saving makes it the project and retires the recovery copy.
    h.get_by_label("Save").click();
    h.run_steps(2);
    assert_eq!(
        project::load(&proj, Slot::Main)
            .expect("saved")
            .labels
            .get(&0)
            .map(|(m, _)| m),
        Some(&map)
    );
    assert!(project::recovery_available(&proj).is_none());
}
