//! Relighting on the built-in sample, whose materials are known exactly:
//! the estimated k_d and i_s against the truth, and the relit top layer
//! under the capture light against the top layer itself.

use glam::Vec3;

use fvv_core::color::encode_u8;
use fvv_core::detail::{DetailParams, split_detail};
use fvv_core::relight::{
    CaptureLight, EstimateParams, RelightFrame, RelightInput, default_sigma, estimate_materials,
    frame_detail, relight_texels,
};
use fvv_core::sequence::{Sequence, SequenceParams};
use fvv_core::shading::ShadowParams;
use fvv_samples::{SampleParams, surface_truth, write_sample};

const UV: u32 = 512;

struct Setup {
    _dir: tempfile::TempDir,
    seq: Sequence,
    frames: Vec<RelightFrame>,
    centres: Vec<Vec3>,
    light: CaptureLight,
}

fn setup() -> Setup {
    let dir = tempfile::tempdir().expect("tempdir");
    let params = SampleParams {
        frames: 4,
        image_size: 384,
        uv_size: UV,
        ..Default::default()
    };
    write_sample(dir.path(), &params, &|_, _| {}).expect("sample");
    let seq = Sequence::open(dir.path(), SequenceParams::default()).expect("scene");
    let cap = seq
        .scene()
        .file
        .lights
        .capture
        .clone()
        .expect("capture light");
    let light = CaptureLight {
        direction: cap.direction(),
        strengths: Some((
            cap.ambient.expect("ambient") as f32,
            cap.strength.expect("strength") as f32,
        )),
    };
    let frames = [0, 2]
        .iter()
        .map(|&f| {
            let labels = seq.scene().load_labels(f).expect("read").expect("labels");
            RelightFrame::load(
                &seq,
                &labels,
                f,
                UV,
                3,
                light.direction,
                ShadowParams::default(),
            )
            .expect("frame")
        })
        .collect();
    let centres = seq.cameras().iter().map(|c| c.centre()).collect();
    Setup {
        _dir: dir,
        seq,
        frames,
        centres,
        light,
    }
}

fn params() -> EstimateParams {
    EstimateParams {
        detail: DetailParams {
            sigma: default_sigma(UV),
            ..DetailParams::default()
        },
        ..EstimateParams::default()
    }
}

fn median(mut v: Vec<f32>) -> f32 {
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, f32::total_cmp).1
}

#[test]
fn estimated_materials_match_the_samples_truth() {
    let s = setup();
    let inputs: Vec<_> = s.frames.iter().map(|f| f.input(&s.centres)).collect();
    let est = estimate_materials(&inputs, s.light, &params()).expect("estimate");
    let truth = surface_truth(UV);
    assert_eq!(est.stats.len(), 5, "all five materials are seen");
    let truth_base = split_detail(&truth.albedo, &truth.labels.ids, UV, UV, &params().detail)
        .expect("filter")
        .base;
    for m in &est.stats {
        // Over the texels some camera saw (no camera sees the soles).
        let seen = s.frames[0].stack.layers[0].as_raw();
        let texels: Vec<usize> = (0..truth.labels.ids.len())
            .filter(|&i| truth.labels.ids[i] == m.id && seen[4 * i + 3] != 0)
            .collect();
        let is_true = truth.specular[texels[0]];
        // k_d is the median of the material's low-pass colour: the same
        // statistic of the true albedo.
        let kd_true = Vec3::from_array(
            [0, 1, 2].map(|k| median(texels.iter().map(|&i| truth_base[i][k]).collect())),
        );
        let is_err = (m.params.is - is_true).abs() / is_true;
        let kd_err = (m.params.kd - kd_true).length() / kd_true.length();
        println!(
            "material {}: i_s {:.4} (truth {is_true:.4}, {:.1} %), k_d {:.3} (truth {kd_true:.3}, {:.1} %)",
            m.id,
            m.params.is,
            100.0 * is_err,
            m.params.kd,
            100.0 * kd_err
        );
        assert!(is_err < 0.05, "material {}: i_s off by {is_err}", m.id);
        // The shoes are two-tone, and their white soles face the floor: the
        // cameras see them edge-on and the capture light never reaches
        // them, so their de-shaded colour rests on the ambient term alone.
        let kd_bound = if m.id == 5 { 0.5 } else { 0.10 };
        assert!(kd_err < kd_bound, "material {}: k_d off by {kd_err}", m.id);
    }
}

#[test]
fn relit_top_layer_under_the_capture_light_is_the_top_layer() {
    let s = setup();
    let inputs: Vec<_> = s.frames.iter().map(|f| f.input(&s.centres)).collect();
    let params = params();
    let est = estimate_materials(&inputs, s.light, &params).expect("estimate");
    let frame = &s.frames[0];
    let split = frame_detail(&inputs[0], &est, s.light.direction, &params).expect("detail");
    let top = frame.stack.layers[0].as_raw();
    let (mut sum, mut sq, mut n, mut worst) = (0.0f64, 0.0f64, 0usize, 0u8);
    // Specular terms depend on the viewer: shade the texels of each
    // camera's share of the top layer as that camera saw them.
    for (c, &eye) in s.centres.iter().enumerate() {
        let relit = relight_texels(&RelightInput {
            surface: &frame.surface,
            labels: &frame.labels,
            detail: &split.detail,
            materials: &est.materials,
            lighting: &est.capture,
            shadows: std::slice::from_ref(&frame.shadow_capture),
            eye,
        })
        .expect("relight");
        for (i, r) in relit.iter().enumerate() {
            let covered = frame.surface.kind[i] != 0 && frame.labels[i] != 0;
            if !covered || usize::from(top[4 * i + 3]) != c + 1 {
                continue;
            }
            let r = r.expect("surface texel is shaded");
            for k in 0..3 {
                let d = (i32::from(encode_u8(r[k])) - i32::from(top[4 * i + k])).unsigned_abs();
                sum += f64::from(d);
                sq += f64::from(d * d);
                worst = worst.max(d as u8);
                n += 1;
            }
        }
    }
    let mean = sum / n as f64;
    let psnr = 10.0 * (255.0f64 * 255.0 / (sq / n as f64)).log10();
    println!(
        "relit top layer vs top layer: mean |Δ| {mean:.2}/255, PSNR {psnr:.2} dB, max {worst}/255 over {} texels ({} frames of the sample)",
        n / 3,
        s.seq.frames()
    );
    // What remains is the material model itself: k_d + ρ·k_D gives back
    // the albedo only where the material's low-pass equals its k_d (the
    // two-tone shoes do not), plus 8-bit rounding of the layers.
    assert!(n > 100_000);
    assert!(mean < 4.0, "mean difference {mean}/255");
    assert!(psnr > 30.0, "PSNR {psnr}");
}
