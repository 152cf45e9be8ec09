//! The studio driven through its accessible labels, as an artist would:
//! materials, a brush stroke, a flood fill, undo and redo, save and
//! reopen. Every step asserts on the label map's texels.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use egui::{Key, Modifiers, Pos2};
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use glam::Vec2;

use fvv_app::studio::{Command, StudioApp};
use fvv_core::labels::LabelMap;
use fvv_core::metrics::label_scores;
use fvv_core::project::{self, MaterialEntry, ProjectData, Settings, Slot, ViewState};
use fvv_core::scene::Scene;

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

/// Steps until the save started by the last input has been written.
fn wait_for_save(h: &mut Harness<'_, StudioApp>) {
    h.run_steps(1);
    for _ in 0..1000 {
        if !h.state().saving() {
            break;
        }
        h.step();
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(!h.state().saving(), "the save did not finish");
    h.run_steps(1);
}

/// A press at `a`, `steps` pointer moves on the way, and a release at `b`
/// (`a == b` is a click), each followed by a frame.
fn drag(h: &mut Harness<'_, StudioApp>, a: Pos2, b: Pos2, steps: usize) {
    h.hover_at(a);
    h.step();
    h.drag_at(a);
    h.step();
    for k in 1..=steps {
        h.hover_at(a + (b - a) * (k as f32 / steps as f32));
        h.step();
    }
    h.drop_at(b);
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
    setup_scene(dir, 2, 64).0
}

/// A sample scene of `frames` frames with ground truth labels of
/// `truth_uv`² texels, and a fresh project on it; returns the project
/// folder and the scene.
fn setup_scene(dir: &Path, frames: usize, truth_uv: u32) -> (std::path::PathBuf, Scene) {
    let scene = dir.join("scene");
    let params = fvv_samples::SampleParams {
        frames,
        image_size: 128,
        uv_size: truth_uv,
        ..Default::default()
    };
    fvv_samples::write_sample(&scene, &params, &|_, _| {}).expect("sample");
    let proj = dir.join("scene.fvvproj");
    let data = ProjectData {
        relight: Default::default(),
        scene: project::relative_scene_path(&proj, &scene),
        uv_size: UV,
        materials: Vec::new(),
        labels: Default::default(),
        confidence: Default::default(),
        settings: Settings::default(),
        view: ViewState::default(),
    };
    project::save(&proj, &data, Slot::Main).expect("project");
    (proj, Scene::open(&scene).expect("scene"))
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
    drag(&mut h, a, b, 8);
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
    drag(&mut h, s, s, 0);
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
    wait_for_save(&mut h);
    assert!(
        !h.state().document().expect("open").is_dirty(),
        "{:?}",
        h.state().message()
    );
    let on_disk = project::load(&proj, Slot::Main).expect("saved project loads");
    assert_eq!(on_disk.labels.get(&0).map(|(m, _)| &**m), Some(&filled));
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
        drag(&mut h, a, b, 1);
        h.run_steps(2);
        assert_eq!(labels(&h) != before, expect_change, "{tool}");
        if tool == "Brush" {
            h.get_by_label("Locked").click();
            h.run_steps(2);
            assert!(h.state().document().expect("open").data.materials[0].locked);
        }
    }
}

/// Ctrl+Z while a material's name is being typed belongs to the text
/// field: the stroke before it stays, and so does its redo history.
#[test]
fn undo_while_renaming_leaves_strokes_alone() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path());
    let mut h = harness(&proj);
    h.get_by_label("Add material").click();
    h.run_steps(2);
    let (a, b) = (screen(&h, 30.0, 40.0), screen(&h, 90.0, 40.0));
    h.get_by_label("Brush").click();
    h.run_steps(1);
    drag(&mut h, a, b, 1);
    h.run_steps(2);
    let painted = labels(&h);
    assert!(painted.ids.contains(&1), "the stroke painted");
    h.get_by_label("Rename").click();
    h.run_steps(2);
    h.key_press(Key::A);
    h.key_press_modifiers(Modifiers::COMMAND, Key::Z);
    h.run_steps(2);
    assert_eq!(
        labels(&h),
        painted,
        "Ctrl+Z in the name field undid a stroke"
    );
    h.key_press(Key::Enter);
    h.run_steps(2);
    let doc = h.state().document().expect("open");
    assert_eq!(labels(&h), painted);
    assert!(doc.can_undo(), "the stroke is still undoable");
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
    data.labels.insert(0, (Arc::new(map.clone()), true));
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
    wait_for_save(&mut h);
    assert_eq!(
        project::load(&proj, Slot::Main)
            .expect("saved")
            .labels
            .get(&0)
            .map(|(m, _)| &**m),
        Some(&map)
    );
    assert!(project::recovery_available(&proj).is_none());
}

// Label propagation.

/// Frames of the propagation scene.
const FRAMES: usize = 4;

/// A 4-frame scene whose ground truth is at the project's size, a project
/// with the scene's materials, frame 0's truth as the one keyframe and a
/// wrong propagated map on frame 2; returns the project and the truth.
fn setup_propagation(dir: &Path) -> (std::path::PathBuf, Vec<LabelMap>) {
    let (proj, scene) = setup_scene(dir, FRAMES, UV);
    let truth: Vec<LabelMap> = (0..FRAMES)
        .map(|f| scene.load_labels(f).expect("labels").expect("truth"))
        .collect();
    let mut data = project::load(&proj, Slot::Main).expect("project");
    let mut ids: Vec<u8> = truth[0].ids.iter().copied().filter(|&v| v != 0).collect();
    ids.sort_unstable();
    ids.dedup();
    assert!(ids.len() >= 3, "the sample has several materials: {ids:?}");
    data.materials = ids
        .iter()
        .map(|&id| MaterialEntry {
            id,
            name: format!("m{id}"),
            colour: fvv_core::labels::palette_colour(id),
            visible: true,
            locked: false,
        })
        .collect();
    let mut wrong = LabelMap::new(UV, UV);
    wrong.ids.fill(ids[0]);
    data.labels.insert(0, (Arc::new(truth[0].clone()), true));
    data.labels.insert(2, (Arc::new(wrong), false));
    data.confidence.insert(2, 0.25);
    project::save(&proj, &data, Slot::Main).expect("project");
    (proj, truth)
}

/// Steps until the propagation run has ended and its results landed.
fn wait_for_propagation(h: &mut Harness<'_, StudioApp>) {
    for _ in 0..3000 {
        h.step();
        if !h.state().propagating() {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(
        !h.state().propagating(),
        "propagation did not finish: {:?}",
        h.state().message()
    );
    h.run_steps(2);
}

fn data(h: &Harness<'_, StudioApp>) -> ProjectData {
    h.state().document().expect("open").data.clone()
}

fn miou(a: &LabelMap, b: &LabelMap) -> f64 {
    label_scores(a, b, 2).expect("same size").miou
}

/// Clicks the timeline over frame `f`.
fn click_timeline(h: &mut Harness<'_, StudioApp>, f: usize) {
    let r = h.get_by_label("Timeline").rect();
    let p = Pos2::new(
        r.left() + r.width() * (f as f32 + 0.5) / FRAMES as f32,
        r.top() + 8.0,
    );
    drag(h, p, p, 0);
    h.run_steps(2);
}

#[test]
fn propagate_all_frames_lands_as_one_undo_step() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (proj, truth) = setup_propagation(tmp.path());
    let mut h = harness(&proj);
    let before = data(&h);

    h.get_by_label("Propagate all frames").click();
    h.step();
    assert!(h.state().propagating());
    wait_for_propagation(&mut h);
    let after = data(&h);
    let msg = h.state().message().unwrap_or_default().to_string();
    assert!(msg.contains("Propagated 3 frames"), "{msg}");

    assert!(
        after.labels[&0] == before.labels[&0],
        "the keyframe is untouched"
    );
    let doc = h.state().document().expect("open");
    for (f, t) in truth.iter().enumerate().skip(1) {
        let (m, key) = &after.labels[&f];
        assert!(!key, "frame {f} is propagated, not a keyframe");
        let c = after.confidence[&f];
        assert!(c > 0.5 && c <= 1.0, "frame {f}: confidence {c}");
        // The exact sample keeps its labels in place: propagation must too.
        let score = miou(m, t);
        assert!(score > 0.9, "frame {f}: mIoU {score}");
        let shown = doc.truth_iou[&f];
        assert!(
            (f64::from(shown) - score).abs() < 1e-4,
            "{shown} vs {score}"
        );
    }
    assert_eq!(after.confidence.len(), 3, "keyframes have no confidence");

    // The uncertainty overlay tints the texels propagation doubted.
    assert!(h.state().doubt(0).is_none(), "the keyframe is certain");
    h.state_mut().push(Command::SetFrame(2));
    h.run_steps(2);
    let doubted = h.state().doubt(2).expect("a propagated frame").to_vec();
    assert!(!doubted.is_empty(), "boundary texels are never certain");
    if let Some(&(i, d)) = doubted.iter().max_by_key(|e| e.1) {
        let (x, y) = (i % UV, i / UV);
        let plain = h.state().overlay_pixel(x, y).expect("texel");
        h.get_by_label("Uncertainty").click();
        h.run_steps(2);
        let tinted = h.state().overlay_pixel(x, y).expect("texel");
        assert_ne!(plain, tinted, "doubt {d} at texel {i} shows");
        assert!(
            tinted[0] >= plain[0] && tinted[2] >= plain[2],
            "towards magenta"
        );
        h.get_by_label("Uncertainty").click();
        h.run_steps(2);
        assert_eq!(h.state().overlay_pixel(x, y), Some(plain), "and goes again");
    }

    // One undo step restores every touched frame.
    h.get_by_label("Undo").click();
    h.run_steps(2);
    let undone = data(&h);
    assert!(undone.labels == before.labels, "undo restores every frame");
    assert_eq!(undone.confidence, before.confidence);
    assert!(!h.state().document().expect("open").can_undo());
    h.get_by_label("Redo").click();
    h.run_steps(2);
    assert!(data(&h).labels == after.labels, "redo reapplies the run");

    // The timeline jumps to frames; so does the least confident one.
    click_timeline(&mut h, 3);
    assert_eq!(data(&h).view.frame, 3);
    let least = after
        .confidence
        .iter()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map(|(&f, _)| f)
        .expect("some");
    h.get_by_label("Least confident frame").click();
    h.run_steps(2);
    assert_eq!(data(&h).view.frame, least);

    // Painting a propagated frame makes it a keyframe.
    h.state_mut().push(Command::SetFrame(1));
    h.run_steps(2);
    let p = screen(&h, 60.0, 60.0);
    drag(&mut h, p, p, 0);
    h.run_steps(2);
    let painted = data(&h);
    assert!(painted.labels[&1].1, "the painted frame is a keyframe");
    assert!(
        h.state().doubt(1).is_none(),
        "painted labels are no longer doubted"
    );
    // Undo and redo changed every frame's labels since, so no doubt is left.
    assert!(h.state().doubt(3).is_none(), "undo and redo drop the doubt");
    assert!(!painted.confidence.contains_key(&1));

    // Confidences survive a save.
    h.key_press_modifiers(Modifiers::COMMAND, Key::S);
    wait_for_save(&mut h);
    let on_disk = project::load(&proj, Slot::Main).expect("saved");
    assert_eq!(on_disk.confidence, painted.confidence);
    assert!(on_disk.labels == painted.labels, "labels and flags saved");
}

#[test]
fn propagate_from_this_frame_on_promotes_it_and_keeps_earlier_frames() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (proj, _) = setup_propagation(tmp.path());
    let mut h = harness(&proj);
    let before = data(&h);

    // A frame without labels cannot be propagated from: the artist hears why.
    h.state_mut().push(Command::SetFrame(3));
    h.run_steps(2);
    h.get_by_label("Propagate from this frame on").click();
    h.run_steps(2);
    assert!(!h.state().propagating());
    let msg = h.state().message().unwrap_or_default().to_string();
    assert!(msg.contains("Frame 3 has no labels"), "{msg}");

    // From frame 2 on: frame 2 becomes a keyframe with its labels as they
    // were, frame 3 is propagated, frames 0 and 1 are left alone.
    h.state_mut().push(Command::SetFrame(2));
    h.run_steps(2);
    h.get_by_label("Propagate from this frame on").click();
    h.step();
    wait_for_propagation(&mut h);
    let after = data(&h);
    assert!(
        after.labels[&2] == (before.labels[&2].0.clone(), true),
        "frame 2 keeps its labels and is a keyframe: {:?}",
        h.state().message()
    );
    assert!(!after.confidence.contains_key(&2));
    assert!(!after.labels[&3].1);
    assert!(after.confidence.contains_key(&3));
    assert!(after.labels[&0] == before.labels[&0], "frame 0 untouched");
    assert!(
        !after.labels.contains_key(&1),
        "frame 1 is before the range"
    );
    // Frame 3 follows frame 2's (wrong, uniform) labels, not frame 0's.
    let id = before.labels[&2].0.ids[0];
    let share = after.labels[&3].0.ids.iter().filter(|&&v| v == id).count() as f64
        / after.labels[&3]
            .0
            .ids
            .iter()
            .filter(|&&v| v != 0)
            .count()
            .max(1) as f64;
    assert!(share > 0.9, "frame 3 carries frame 2's labels: {share}");

    // The keyframe flag can be cleared and set again, each one undo step.
    h.get_by_label("Clear keyframe").click();
    h.run_steps(2);
    assert!(!data(&h).labels[&2].1);
    h.get_by_label("Make keyframe").click();
    h.run_steps(2);
    assert!(data(&h).labels[&2].1);
    h.get_by_label("Undo").click();
    h.run_steps(1);
    h.get_by_label("Undo").click();
    h.run_steps(1);
    h.get_by_label("Undo").click();
    h.run_steps(2);
    let undone = data(&h);
    assert!(
        undone.labels == before.labels,
        "three undos restore the start"
    );
    assert_eq!(undone.confidence, before.confidence);
}

#[test]
fn cancelled_propagation_leaves_the_document_unchanged() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (proj, _) = setup_propagation(tmp.path());
    let mut h = harness(&proj);
    let before = data(&h);
    h.get_by_label("Propagate all frames").click();
    h.run_steps(2);
    // No result lands before Cancel has been on screen for a frame, so a
    // Cancel in the very next frame always wins. A pointer click spans
    // three frames (move, press, release); the accessibility action is
    // one, which makes it that next frame.
    h.get_by_label("Cancel propagation").click_accesskit();
    h.step();
    wait_for_propagation(&mut h);
    assert!(data(&h) == before, "{:?}", h.state().message());
    assert!(!h.state().document().expect("open").can_undo());
    let msg = h.state().message().unwrap_or_default().to_string();
    assert!(msg.contains("cancelled"), "{msg}");
}

#[test]
fn propagation_without_a_keyframe_explains_what_to_do() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let proj = setup(tmp.path());
    let mut h = harness(&proj);
    h.get_by_label("Propagate all frames").click();
    h.run_steps(2);
    assert!(!h.state().propagating());
    let msg = h.state().message().unwrap_or_default().to_string();
    assert!(msg.contains("No keyframe yet"), "{msg}");
}
