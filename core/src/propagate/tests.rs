//! Tests of the propagation driver and its stages on small synthetic sequences.

use super::motion::box_sum;
use super::step::{REACH, Sparse, sample_probs};
use super::*;
use crate::flow::Flow;
use proptest::prelude::*;

#[test]
fn one_hot_round_trips_through_argmax() {
    let mut m = LabelMap::new(4, 2);
    m.ids = vec![0, 1, 1, 3, 3, 0, 1, 3];
    let p = Probs::one_hot(&m, &[0, 1, 3]);
    assert_eq!(p.argmax(), m);
    assert!(
        p.data
            .chunks(3)
            .all(|c| (c.iter().sum::<f32>() - 1.0).abs() < 1e-6)
    );
}

#[test]
fn box_sum_matches_a_direct_sum() {
    let (w, h, r) = (7, 5, 2);
    let src: Vec<f32> = (0..w * h).map(|i| ((i * 37) % 11) as f32).collect();
    let fast = box_sum(&src, w, h, r);
    for y in 0..h {
        for x in 0..w {
            let mut want = 0.0;
            for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
                for xx in x.saturating_sub(r)..=(x + r).min(w - 1) {
                    want += src[yy * w + xx];
                }
            }
            assert!((fast[y * w + x] - want).abs() < 1e-4, "({x}, {y})");
        }
    }
}

#[test]
fn sampling_reads_chart_texels_only_and_hard_warp_moves() {
    let mut m = LabelMap::new(5, 1);
    m.ids = vec![0, 0, 1, 0, 0];
    let p = Probs::one_hot(&m, &[0, 1]);
    let mut out = [0.0; 2];
    assert!(sample_probs(&p, &[true; 5], 1.5, 0.0, &mut out));
    assert_eq!(out, [0.5, 0.5]);
    // Texel 1 outside the charts: only texel 2 is read.
    let covered = [true, false, true, true, true];
    assert!(sample_probs(&p, &covered, 1.5, 0.0, &mut out));
    assert_eq!(out, [0.0, 1.0]);
    assert!(!sample_probs(&p, &[false; 5], 1.0, 0.0, &mut out));
    let shift = Flow {
        width: 5,
        height: 1,
        uv: vec![[1.0, 0.0]; 5],
        confidence: vec![1.0; 5],
    };
    assert_eq!(hard_warp(&m, &shift).ids, vec![0, 1, 0, 0, 0]);
}

#[test]
fn active_set_is_the_neighbourhood_of_boundaries() {
    let mut m = LabelMap::new(40, 3);
    for (i, v) in m.ids.iter_mut().enumerate() {
        *v = 1 + u8::from(i % 40 >= 20);
    }
    let active = active_set(&m, &[true; 120]);
    let xs: std::collections::BTreeSet<u32> = active.iter().map(|i| i % 40).collect();
    let want: std::collections::BTreeSet<u32> =
        ((19 - REACH as u32)..=(20 + REACH as u32)).collect();
    assert_eq!(xs, want);
    let sp = Sparse::of(&Probs::one_hot(&m, &[0, 1, 2]), &active);
    let d = sp.dense(0.0);
    assert_eq!(d, Probs::one_hot(&m, &[0, 1, 2]));
}

/// A `w`² texture of two materials split at column `edge(f)`, each with
/// its own colour and fine texture, lit by a gain that changes per frame;
/// the outer two-texel frame lies outside the charts.
fn scene(w: u32, f: usize, edge: impl Fn(usize) -> f32) -> (RgbaImage, LabelMap) {
    let mut img = RgbaImage::new(w, w);
    let mut lab = LabelMap::new(w, w);
    let gain = 0.8 + 0.2 * (f as f32 * 0.7).sin();
    let e = edge(f);
    for y in 0..w {
        for x in 0..w {
            let i = (y * w + x) as usize;
            if x < 2 || y < 2 || x + 2 >= w || y + 2 >= w {
                continue;
            }
            // The surface slides with the edge: texture moves with it.
            let u = x as f32 - (e - edge(0));
            let tex = 0.5 + 0.25 * (u * 0.9).sin() * (y as f32 * 0.7).cos();
            let right = x as f32 + 0.5 > e;
            let base = if right {
                [0.2, 0.3, 0.8]
            } else {
                [0.8, 0.5, 0.3]
            };
            let c = base.map(|b| ((b * tex * gain) * 255.0) as u8);
            img.put_pixel(x, y, image::Rgba([c[0], c[1], c[2], 1]));
            lab.ids[i] = if right { 2 } else { 1 };
        }
    }
    (img, lab)
}

/// The label grid of a test texture: chart texels are those with data.
fn chart_grid(img: &RgbaImage) -> UvGrid {
    UvGrid {
        width: img.width(),
        height: img.height(),
        covered: img.pixels().map(|p| p.0[3] > 0).collect(),
        seams: Vec::new(),
        mesh: None,
    }
}

fn run(
    frames: usize,
    range: Range<usize>,
    keys: &[usize],
    edge: &(dyn Fn(usize) -> f32 + Sync),
) -> Result<Vec<FrameResult>, PropagateError> {
    let w = 48;
    let grid = chart_grid(&scene(w, 0, edge).0);
    let keyframes: BTreeMap<usize, LabelMap> =
        keys.iter().map(|&k| (k, scene(w, k, edge).1)).collect();
    let tops: Vec<RgbaImage> = (0..frames).map(|f| scene(w, f, edge).0).collect();
    let calls = std::sync::Mutex::new(Vec::new());
    let on_frame = |f: usize, _: &FrameResult| calls.lock().expect("lock").push(f);
    let progress = Progress::new();
    let out = propagate(
        &PropagateRequest {
            sequence: &tops,
            grid: &grid,
            range: range.clone(),
            keyframes: &keyframes,
            params: &PropagateParams::preset(Preset::Fast),
            on_frame: Some(&on_frame),
        },
        &progress,
    )?;
    assert_eq!(progress.done(), range.len(), "progress counts the range");
    let mut calls = calls.into_inner().expect("lock");
    calls.sort_unstable();
    assert_eq!(calls, range.collect::<Vec<_>>(), "one call per frame");
    Ok(out)
}

#[test]
fn follows_a_moving_boundary_better_than_copying() {
    let edge = |f: usize| 20.0 + 0.4 * f as f32;
    let out = run(16, 0..16, &[0], &edge).expect("test input is valid");
    let (_, truth) = scene(48, 15, edge);
    let (_, key) = scene(48, 0, edge);
    let ours =
        crate::metrics::label_scores(&out[15].labels, &truth, 1).expect("test input is valid");
    let copy = crate::metrics::label_scores(&key, &truth, 1).expect("test input is valid");
    assert!(
        ours.miou > copy.miou + 0.02,
        "ours {} copy {}",
        ours.miou,
        copy.miou
    );
    assert!(ours.miou > 0.95, "ours {}", ours.miou);
    for r in &out {
        assert!(r.labels.ids.iter().all(|&l| l <= 2), "no invented label");
        assert!((0.0..=1.0).contains(&r.confidence));
    }
}

#[test]
fn ranges_keyframes_and_errors() {
    let edge = |f: usize| 20.0 + 0.3 * f as f32;
    let full = run(10, 0..10, &[3, 8], &edge).expect("test input is valid");
    // Keyframes come back as painted.
    assert_eq!(full[3].labels, scene(48, 3, edge).1);
    assert_eq!(full[8].labels, scene(48, 8, edge).1);
    // "From frame 8 on" gives the same frames as the full run.
    let tail = run(10, 8..10, &[3, 8], &edge).expect("test input is valid");
    assert_eq!(tail.len(), 2);
    assert_eq!(tail[1].labels, full[9].labels);
    assert!(matches!(
        run(10, 0..10, &[12], &edge),
        Err(PropagateError::KeyframeOutOfRange { frame: 12, .. })
    ));
    assert!(matches!(
        run(10, 0..10, &[], &edge),
        Err(PropagateError::NoKeyframe)
    ));
    assert!(matches!(
        run(10, 4..11, &[0], &edge),
        Err(PropagateError::Range {
            start: 4,
            end: 11,
            frames: 10
        })
    ));
}

#[test]
fn cancel_stops() {
    let (img, lab) = scene(16, 0, |_| 8.0);
    let grid = chart_grid(&img);
    let tops = vec![img; 5];
    let progress = Progress::new();
    progress.cancel();
    let r = propagate(
        &PropagateRequest {
            sequence: &tops,
            grid: &grid,
            range: 0..5,
            keyframes: &BTreeMap::from([(0, lab)]),
            params: &PropagateParams::default(),
            on_frame: None,
        },
        &progress,
    );
    assert!(matches!(r, Err(PropagateError::Cancelled)));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// On any images (noise, constant, black, saturated) and any key
    /// labels, one step keeps every texel's probabilities in [0, 1]
    /// summing to one, and never produces a label no keyframe has.
    #[test]
    fn step_keeps_probabilities_and_labels(
        seed in any::<u64>(),
        kind in 0u8..4,
        ids in proptest::collection::vec(prop_oneof![Just(0u8), Just(1u8), Just(4u8), Just(9u8)], 24 * 24),
    ) {
        let w = 24u32;
        let mut rng = crate::rng::Rng::new(seed);
        let mut next = move || (rng.next_u64() >> 56) as u8;
        let mut img = |alpha_holes: bool| {
            RgbaImage::from_fn(w, w, |_, _| {
                let v = match kind { 0 => next(), 1 => 128, 2 => 0, _ => 255 };
                let a = if alpha_holes && next() < 20 { 0 } else { 1 };
                image::Rgba([v, next() / 2 + v / 2, v, a])
            })
        };
        let (a, b) = (img(false), img(true));
        let labels = LabelMap { width: w, height: w, ids };
        let covered: Vec<bool> = (0..(w * w) as usize).map(|i| i % 7 != 3).collect();
        let set = label_set(&BTreeMap::from([(0, labels.clone())])).expect("test input is valid");
        let params = PropagateParams::preset(Preset::Fast);
        let grid = UvGrid { width: w, height: w, covered: covered.clone(), seams: Vec::new(), mesh: None };
        let key = make_key(&a, &labels, &set, &grid, &params);
        let app = Appearance::learn(&[(&a, &labels)], &set);
        let t = step(State::start(&key, &labels), &b, &key, 4, &covered, &[], &app, &params, true).expect("test input is valid");
        let k = set.len();
        for p in [&t.next.carry, &t.post.as_ref().expect("kept").dense(params.floor)] {
            for q in p.data.chunks(k) {
                prop_assert!(q.iter().all(|v| (0.0..=1.0 + 1e-5).contains(v)));
                prop_assert!((q.iter().sum::<f32>() - 1.0).abs() < 1e-4);
            }
        }
        prop_assert!(t.result.labels.ids.iter().all(|l| set.contains(l)));
        prop_assert!(t.result.confidence.is_finite());
    }
}

#[test]
fn expected_miou_is_one_when_certain_and_counts_doubt_by_hand() {
    let labels = LabelMap {
        width: 4,
        height: 1,
        ids: vec![1, 1, 2, 2],
    };
    let set = [0u8, 1, 2];
    let certain = Probs::one_hot(&labels, &set);
    assert_eq!(
        super::step::expected_miou(&certain, &labels, &[0, 1, 2, 3]),
        1.0
    );
    // Texel 1 is label 1 with probability 0.5, else 2. Material 1:
    // E[TP] = 1.5, |L| = 2, E[|T|] = 1.5 → 1.5 / 2 = 0.75. Material 2:
    // E[TP] = 2, |L| = 2, E[|T|] = 2.5 → 2 / 2.5 = 0.8.
    let mut soft = certain.clone();
    soft.data[3..6].copy_from_slice(&[0.0, 0.5, 0.5]);
    let e = super::step::expected_miou(&soft, &labels, &[1]);
    assert!((e - 0.775).abs() < 1e-6, "{e}");
    // Outside the active texels nothing is in doubt.
    assert_eq!(super::step::expected_miou(&soft, &labels, &[0]), 1.0);
}

#[test]
fn no_creep_where_nothing_moves_under_changing_light() {
    // The boundary stands still while the light's gain changes every frame.
    let edge = |_: usize| 20.0;
    let out = run(12, 0..12, &[0], &edge).expect("test input is valid");
    let (_, key) = scene(48, 0, edge);
    for (f, r) in out.iter().enumerate() {
        let moved = r
            .labels
            .ids
            .iter()
            .zip(&key.ids)
            .filter(|(a, b)| a != b)
            .count();
        assert_eq!(moved, 0, "frame {f}: {moved} texels crept");
        assert!(
            r.expected_miou > 0.99 && r.expected_miou <= 1.0,
            "frame {f}: {}",
            r.expected_miou
        );
    }
}

#[test]
fn the_dis_anchor_still_runs_where_asked() {
    // Without the mesh motion the keyframe term falls back to a DIS flow.
    let w = 48;
    let edge = |f: usize| 20.0 + 0.4 * f as f32;
    let grid = chart_grid(&scene(w, 0, edge).0);
    let keyframes = BTreeMap::from([(0, scene(w, 0, edge).1)]);
    let tops: Vec<RgbaImage> = (0..6).map(|f| scene(w, f, edge).0).collect();
    let params = PropagateParams {
        key_motion: None,
        ..PropagateParams::preset(Preset::Fast)
    };
    let out = propagate(
        &PropagateRequest {
            sequence: &tops,
            grid: &grid,
            range: 0..6,
            keyframes: &keyframes,
            params: &params,
            on_frame: None,
        },
        &Progress::new(),
    )
    .expect("test input is valid");
    let (_, truth) = scene(w, 5, edge);
    let s = crate::metrics::label_scores(&out[5].labels, &truth, 1).expect("same size");
    assert!(s.miou > 0.9, "{}", s.miou);
}
