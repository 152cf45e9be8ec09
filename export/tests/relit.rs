//! A relit export of the built-in sample read back: every chunk verifies,
//! the material map is the labels on the atlas exactly, the detail map
//! decodes to the estimate's `k_D` within the format's error where a
//! material reads it, and the materials table is the estimate's.

use fvv_core::progress::Progress;
use fvv_core::relight::{
    CaptureLight, LabelSource, RelightFrame, estimate_materials, frame_detail, load_labels,
    material_of,
};
use fvv_core::sequence::{Sequence, SequenceParams};
use fvv_export::relit::detail_value;
use fvv_export::{RelitParams, decode_level, export_relit};
use fvv_package::{ChunkKind, Package};

const UV: u32 = 128;

#[test]
fn a_relit_export_reads_back() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scene_dir = tmp.path().join("scene");
    let sp = fvv_samples::SampleParams {
        frames: 2,
        image_size: 128,
        uv_size: UV,
        ..Default::default()
    };
    fvv_samples::write_sample(&scene_dir, &sp, &|_, _| {}).expect("sample");
    let seq = Sequence::open(&scene_dir, SequenceParams::default()).expect("sequence");
    let out = tmp.path().join("relit.fvvpkg");
    let mut params = RelitParams {
        uv_size: UV,
        ..RelitParams::default()
    };
    params.estimate.detail.sigma = fvv_core::relight::default_sigma(UV);
    let report = export_relit(&seq, &out, &params, &Progress::new())
        .expect("export")
        .expect("not cancelled");
    assert_eq!(report.frames, 2);
    let mut pkg = Package::open(&out).expect("opens");
    pkg.verify().expect("every chunk verifies");
    let m = pkg.manifest().clone();
    assert!(m.modes.relit && !m.modes.layered);
    assert!(!m.materials.is_empty());
    assert!(m.detail_range > 0.0);
    // The estimate the export made, made again.
    let scene = seq.scene();
    let light = scene.file.lights.capture.clone().expect("capture light");
    let l = light.direction();
    let centres: Vec<glam::Vec3> = seq.cameras().iter().map(|c| c.centre()).collect();
    let frames: Vec<RelightFrame> = (0..2)
        .map(|f| {
            let labels = load_labels(&seq, &LabelSource::Scene, f).expect("labels");
            RelightFrame::load(&seq, &labels, f, UV, params.layers, l, params.shadow)
                .expect("frame")
        })
        .collect();
    let inputs: Vec<_> = frames.iter().map(|f| f.input(&centres)).collect();
    let strengths = match (light.strength, light.ambient) {
        (Some(d), Some(a)) => Some((a as f32, d as f32)),
        _ => None,
    };
    let est = estimate_materials(
        &inputs,
        CaptureLight {
            direction: l,
            strengths,
        },
        &params.estimate,
    )
    .expect("estimate");
    for mat in &m.materials {
        let e = material_of(&est.materials, mat.id);
        assert!(
            (mat.kd - e.kd.clamp(glam::Vec3::ZERO, glam::Vec3::ONE))
                .abs()
                .max_element()
                < 1e-6
        );
        assert!((mat.rho - e.rho).abs() < 1e-6 && (mat.i_s - e.is.max(0.0)).abs() < 1e-6);
    }
    for (f, input) in inputs.iter().enumerate() {
        let i = pkg
            .lookup(ChunkKind::MaterialMap, f as u32, None)
            .expect("material map");
        let tex = pkg.read_texture(i).expect("texture");
        assert_eq!(
            tex.level(0).expect("base"),
            frames[f].labels.as_slice(),
            "frame {f}"
        );
        let split = frame_detail(input, &est, l, &params.estimate).expect("detail");
        let i = pkg
            .lookup(ChunkKind::DetailMap, f as u32, None)
            .expect("detail map");
        let tex = pkg.read_texture(i).expect("texture");
        let rgba = decode_level(tex.format, tex.level(0).expect("base"), UV, UV).expect("decodes");
        let (mut sum, mut n) = (0.0f64, 0usize);
        for (t, (d, &id)) in split.detail.iter().zip(&frames[f].labels).enumerate() {
            if id == 0 || material_of(&est.materials, id).rho == 0.0 {
                continue;
            }
            let back = detail_value(
                [rgba[4 * t], rgba[4 * t + 1], rgba[4 * t + 2]],
                m.detail_range,
            );
            // What lies beyond the range is clipped to it.
            let r = glam::Vec3::splat(m.detail_range);
            sum += f64::from((back - d.clamp(-r, r)).abs().max_element());
            n += 1;
        }
        let mean = sum / n.max(1) as f64;
        eprintln!(
            "frame {f}: detail map mean error {mean:.4} over {n} texels (range {})",
            m.detail_range
        );
        assert!(n > 1000, "texels with detail: {n}");
        // Within a few 8-bit steps of the range on average (ASTC 8x8).
        assert!(
            mean < f64::from(m.detail_range) * 8.0 / 255.0,
            "mean {mean}"
        );
    }
}

/// A project's tuning wins over the estimate: its k_d, i_s and ρ for a
/// material, and its lights as the package's defaults; labels from memory.
#[test]
fn tuned_materials_and_lights_go_into_the_package() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let scene_dir = tmp.path().join("scene");
    let sp = fvv_samples::SampleParams {
        frames: 2,
        image_size: 96,
        uv_size: 64,
        ..Default::default()
    };
    fvv_samples::write_sample(&scene_dir, &sp, &|_, _| {}).expect("sample");
    let seq = Sequence::open(&scene_dir, SequenceParams::default()).expect("sequence");
    let maps: std::collections::BTreeMap<usize, std::sync::Arc<fvv_core::labels::LabelMap>> = (0
        ..2)
        .map(|f| {
            let m = load_labels(&seq, &LabelSource::Scene, f).expect("labels");
            (f, std::sync::Arc::new(m))
        })
        .collect();
    let id = *maps[&0].ids.iter().find(|&&v| v != 0).expect("a material");
    let tuned = fvv_core::relight::MaterialParams {
        kd: glam::Vec3::new(0.9, 0.1, 0.2),
        is: 0.0,
        rho: 0.5,
    };
    let lighting = fvv_core::relight::Lighting {
        ambient: 0.4,
        ..Default::default()
    };
    let mut params = RelitParams {
        uv_size: 64,
        labels: LabelSource::Maps(std::sync::Arc::new(maps)),
        lighting: Some(lighting.clone()),
        ..RelitParams::default()
    };
    params.materials.insert(id, tuned);
    params.estimate.detail.sigma = fvv_core::relight::default_sigma(64);
    let out = tmp.path().join("tuned.fvvpkg");
    export_relit(&seq, &out, &params, &Progress::new())
        .expect("export")
        .expect("not cancelled");
    let m = Package::open(&out).expect("opens").manifest().clone();
    let mat = m
        .materials
        .iter()
        .find(|x| x.id == id)
        .expect("the tuned material");
    assert_eq!((mat.kd, mat.i_s, mat.rho), (tuned.kd, 0.0, 0.5));
    assert_eq!(m.lights.ambient, 0.4);
    assert_eq!(m.lights.lights.len(), lighting.lights.len());
    // i_s = 0 is reported as a skipped specular term.
    assert!(
        m.skipped.iter().any(|s| s.kind == "specular terms"),
        "{:?}",
        m.skipped
    );
}
