//! Tests of the document model.

use super::history::LabelsChange;
use super::*;
use fvv_core::project::ViewState;
use std::collections::BTreeMap;

fn doc() -> Document {
    Document::new(
        PathBuf::from("p"),
        ProjectData {
            relight: Default::default(),
            scene: "s".into(),
            uv_size: 32,
            materials: Vec::new(),
            labels: BTreeMap::new(),
            confidence: BTreeMap::new(),
            settings: Settings::default(),
            view: ViewState::default(),
        },
    )
}

/// A map of the test size with `id` on texels `range`.
fn filled(id: u8, range: std::ops::Range<usize>) -> LabelMap {
    let mut m = LabelMap::new(32, 32);
    for v in &mut m.ids[range] {
        *v = id;
    }
    m
}

/// Material 1, a keyframe at frame 0 and a propagated frame 2.
fn propagated_doc() -> Document {
    let mut d = doc();
    d.apply(Command::AddMaterial, None).expect("add");
    d.data.labels.insert(0, (Arc::new(filled(1, 0..100)), true));
    d.data
        .labels
        .insert(2, (Arc::new(filled(1, 50..150)), false));
    d.data.confidence.insert(2, 0.5);
    d
}

fn run(frames: &[(usize, LabelMap, f32)], promote: Option<usize>) -> Command {
    Command::ApplyPropagation(Propagation {
        frames: frames
            .iter()
            .map(|(f, l, c)| PropagatedFrame {
                frame: *f,
                labels: l.clone(),
                confidence: *c,
            })
            .collect(),
        iou: frames.iter().map(|(f, _, _)| (*f, 0.25)).collect(),
        promote,
    })
}

#[test]
fn propagation_is_one_step_that_never_touches_keyframes() {
    let mut d = propagated_doc();
    let before = d.data.clone();
    let steps_before = d.undo.len();
    let new = filled(1, 10..20);
    d.apply(
        run(
            &[
                (0, new.clone(), 0.9),
                (1, new.clone(), 0.8),
                (2, new.clone(), 0.7),
            ],
            None,
        ),
        None,
    )
    .expect("apply");
    assert_eq!(d.undo.len(), steps_before + 1, "one undo step");
    assert!(
        matches!(
            d.undo.last(),
            Some(Edit::Frames(c)) if matches!(c[1].labels, LabelsChange::Diff(_))
        ),
        "frame 2 changed few texels: held as a diff"
    );
    assert_eq!(d.data.labels[&0], before.labels[&0], "keyframe kept");
    assert_eq!(d.data.labels[&1], (Arc::new(new.clone()), false));
    assert_eq!(d.data.labels[&2], (Arc::new(new.clone()), false));
    assert_eq!(
        d.data.confidence,
        BTreeMap::from([(1, 0.8), (2, 0.7)]),
        "keyframes have no confidence"
    );
    assert_eq!(d.truth_iou.get(&1), Some(&0.25));
    d.apply(Command::Undo, None).expect("undo");
    assert_eq!(d.data, before, "labels, flags and confidences restored");
    assert!(d.truth_iou.is_empty());
    d.apply(Command::Redo, None).expect("redo");
    assert_eq!(d.data.labels[&1], (Arc::new(new.clone()), false));
    assert_eq!(d.data.labels[&2], (Arc::new(new), false));
    assert_eq!(d.data.confidence.get(&2), Some(&0.7));
}

#[test]
fn propagation_replacing_most_texels_undoes_exactly() {
    let mut d = propagated_doc();
    let before = d.data.clone();
    // Nearly every texel of frame 2 changes: held as a whole map.
    let new = filled(1, 300..1024);
    d.apply(run(&[(2, new.clone(), 0.6)], None), None)
        .expect("apply");
    assert!(matches!(
        d.undo.last(),
        Some(Edit::Frames(c)) if matches!(c[0].labels, LabelsChange::Swap(_))
    ));
    assert_eq!(d.data.labels[&2], (Arc::new(new.clone()), false));
    d.apply(Command::Undo, None).expect("undo");
    assert_eq!(d.data, before);
    d.apply(Command::Redo, None).expect("redo");
    assert_eq!(d.data.labels[&2], (Arc::new(new), false));
    d.apply(Command::Undo, None).expect("undo again");
    assert_eq!(d.data, before);
}

#[test]
fn propagation_from_a_frame_promotes_it_and_cleans_unknown_ids() {
    let mut d = propagated_doc();
    let before = d.data.clone();
    // Id 7 is no material (deleted while the run went on); NaN is no confidence.
    let odd = filled(7, 0..10);
    d.apply(run(&[(3, odd, f32::NAN)], Some(2)), None)
        .expect("apply");
    assert_eq!(d.data.labels[&3], (Arc::new(LabelMap::new(32, 32)), false));
    assert_eq!(d.data.confidence.get(&3), Some(&0.0));
    assert!(d.is_keyframe(2), "the start frame became a keyframe");
    assert_eq!(
        d.data.labels[&2].0, before.labels[&2].0,
        "and kept its labels"
    );
    assert_eq!(d.data.confidence.get(&2), None);
    d.apply(Command::Undo, None).expect("undo");
    assert_eq!(d.data, before);
}

#[test]
fn painting_a_propagated_frame_makes_it_a_keyframe() {
    let mut d = propagated_doc();
    d.apply(Command::SetFrame(2), None).expect("frame");
    d.apply(
        Command::StrokeBegin(Tool::Brush, Vec2::new(20.0, 20.0)),
        None,
    )
    .expect("begin");
    d.apply(Command::StrokeEnd, None).expect("end");
    assert!(d.is_keyframe(2));
    assert_eq!(d.data.confidence.get(&2), None);
    d.apply(Command::Undo, None).expect("undo");
    assert!(!d.is_keyframe(2), "undo gives the flag back");
    assert_eq!(d.data.confidence.get(&2), Some(&0.5));
    assert_eq!(*d.data.labels[&2].0, filled(1, 50..150));
    // A stroke that changes nothing leaves the frame as it was.
    d.apply(Command::SetLocked(1, true), None).expect("lock");
    d.apply(
        Command::StrokeBegin(Tool::Eraser, Vec2::new(20.0, 3.0)),
        None,
    )
    .expect("begin");
    d.apply(Command::StrokeEnd, None).expect("end");
    assert!(!d.is_keyframe(2));
}

#[test]
fn keyframe_flag_toggles_as_one_step() {
    let mut d = propagated_doc();
    d.apply(Command::SetKeyframe(0, false), None)
        .expect("clear");
    assert!(!d.is_keyframe(0));
    assert!(d.data.labels.contains_key(&0), "labels stay");
    d.apply(Command::SetKeyframe(2, true), None).expect("set");
    assert!(d.is_keyframe(2));
    assert_eq!(d.data.confidence.get(&2), None);
    d.apply(Command::Undo, None).expect("undo");
    assert_eq!(d.data.confidence.get(&2), Some(&0.5));
    d.apply(Command::Undo, None).expect("undo");
    assert!(d.is_keyframe(0));
    let e = d
        .apply(Command::SetKeyframe(5, true), None)
        .expect_err("no labels");
    assert!(e.contains("frame 5"), "{e}");
}

#[test]
fn stroke_is_one_undo_step_and_restores_bytes() {
    let mut d = doc();
    d.apply(Command::AddMaterial, None).expect("add");
    d.apply(Command::StrokeBegin(Tool::Brush, Vec2::new(5.0, 5.0)), None)
        .expect("begin");
    d.apply(Command::StrokeTo(Vec2::new(20.0, 5.0)), None)
        .expect("to");
    d.apply(Command::StrokeEnd, None).expect("end");
    let painted = d.current_labels().expect("map").clone();
    assert!(painted.ids.iter().filter(|&&v| v == 1).count() > 50);
    d.apply(Command::Undo, None).expect("undo");
    assert!(
        d.current_labels().is_none(),
        "the map the stroke created is gone again"
    );
    d.apply(Command::Redo, None).expect("redo");
    assert_eq!(d.current_labels(), Some(&painted));
    assert!(d.is_dirty());
}

#[test]
fn delete_clears_texels_and_undo_restores_them() {
    let mut d = doc();
    d.apply(Command::AddMaterial, None).expect("add");
    d.apply(
        Command::Polygon(vec![
            Vec2::new(1.0, 1.0),
            Vec2::new(10.0, 1.0),
            Vec2::new(10.0, 10.0),
        ]),
        None,
    )
    .expect("poly");
    let before = d.current_labels().expect("map").clone();
    d.apply(Command::Delete(1), None).expect("delete");
    assert!(d.data.materials.is_empty());
    assert!(d.current_labels().expect("map").ids.iter().all(|&v| v == 0));
    d.apply(Command::Undo, None).expect("undo");
    assert_eq!(d.current_labels(), Some(&before));
    assert_eq!(d.data.materials.len(), 1);
}

#[test]
fn recolour_drags_merge_into_one_step() {
    let mut d = doc();
    d.apply(Command::AddMaterial, None).expect("add");
    let original = d.data.materials[0].colour;
    for c in 0..10u8 {
        d.apply(Command::Recolour(1, [c, 0, 0]), None)
            .expect("recolour");
    }
    assert_eq!(d.data.materials[0].colour, [9, 0, 0]);
    d.apply(Command::Undo, None).expect("undo");
    assert_eq!(d.data.materials[0].colour, original);
}

#[test]
fn locked_material_refuses_painting() {
    let mut d = doc();
    d.apply(Command::AddMaterial, None).expect("add");
    d.apply(Command::SetLocked(1, true), None).expect("lock");
    assert!(
        d.apply(Command::StrokeBegin(Tool::Brush, Vec2::new(5.0, 5.0)), None)
            .is_err()
    );
    assert!(d.apply(Command::Delete(1), None).is_err());
}

fn params(is: f32) -> MaterialParams {
    MaterialParams {
        kd: glam::Vec3::new(0.4, 0.3, 0.2),
        is,
        rho: 1.0,
    }
}

#[test]
fn a_material_slider_drag_is_one_undo_step_and_the_next_drag_another() {
    let mut d = doc();
    d.apply(Command::AddMaterial, None).expect("add");
    for k in 1..=5 {
        d.apply(Command::SetMaterialParams(1, params(k as f32 * 0.1)), None)
            .expect("set");
    }
    d.apply(Command::EndGesture, None).expect("end");
    d.apply(Command::SetMaterialParams(1, params(0.9)), None)
        .expect("set");
    assert_eq!(d.data.relight.materials[&1].is, 0.9);
    d.apply(Command::Undo, None).expect("undo");
    assert_eq!(d.data.relight.materials[&1].is, 0.5, "the second drag");
    d.apply(Command::Undo, None).expect("undo");
    assert!(d.data.relight.materials.is_empty(), "the first drag");
    d.apply(Command::Redo, None).expect("redo");
    assert_eq!(d.data.relight.materials[&1].is, 0.5);
    // A change of another kind starts its own step even mid-gesture.
    d.apply(Command::SetSigma(3.0), None).expect("sigma");
    d.apply(Command::SetSigma(4.0), None).expect("sigma");
    d.apply(Command::SetMaterialParams(1, params(0.7)), None)
        .expect("set");
    d.apply(Command::Undo, None).expect("undo");
    assert_eq!(
        (d.data.relight.sigma, d.data.relight.materials[&1].is),
        (4.0, 0.5)
    );
    d.apply(Command::Undo, None).expect("undo");
    assert_eq!(
        d.data.relight.sigma,
        fvv_core::project::RelightSettings::default().sigma,
        "both σ changes were one step"
    );
}

#[test]
fn relight_values_are_checked_and_lights_normalised() {
    let mut d = doc();
    d.apply(Command::AddMaterial, None).expect("add");
    let revision = d.revision();
    assert!(
        d.apply(Command::SetMaterialParams(2, params(0.1)), None)
            .is_err(),
        "no material 2"
    );
    assert!(
        d.apply(Command::SetMaterialParams(1, params(f32::NAN)), None)
            .is_err()
    );
    assert!(d.apply(Command::SetSigma(f32::INFINITY), None).is_err());
    let mut l = fvv_core::relight::Lighting::default();
    l.lights[0].direction = glam::Vec3::ZERO;
    assert!(d.apply(Command::SetLighting(l.clone()), None).is_err());
    assert_eq!(d.revision(), revision, "refusals change nothing");
    assert_eq!(d.data.relight, Default::default());
    l.lights[0].direction = glam::Vec3::new(3.0, 0.0, 4.0);
    l.lights[0].strength = -1.0;
    d.apply(Command::SetLighting(l), None).expect("light");
    let got = d.data.relight.lighting.lights[0];
    assert!((got.direction - glam::Vec3::new(0.6, 0.0, 0.8)).length() < 1e-6);
    assert_eq!(got.strength, 0.0);
    d.apply(Command::SetSigma(0.01), None).expect("sigma");
    assert_eq!(d.data.relight.sigma, relight::SIGMA_RANGE.0);
}

#[test]
fn an_estimate_lands_as_one_step_for_the_materials_that_exist() {
    let mut d = doc();
    d.apply(Command::AddMaterial, None).expect("add");
    d.apply(Command::SetMaterialParams(1, params(0.3)), None)
        .expect("set");
    let capture = fvv_core::relight::Lighting::default();
    let e = EstimateResult {
        materials: [(1, params(0.05)), (7, params(0.2))].into_iter().collect(),
        capture: capture.clone(),
    };
    d.apply(Command::ApplyEstimate(e), None).expect("estimate");
    assert_eq!(d.data.relight.materials[&1].is, 0.05);
    assert!(
        !d.data.relight.materials.contains_key(&7),
        "material 7 does not exist"
    );
    assert_eq!(d.data.relight.capture, Some(capture));
    d.apply(Command::Undo, None).expect("undo");
    assert_eq!(d.data.relight.materials[&1].is, 0.3);
    assert_eq!(d.data.relight.capture, None);
}
