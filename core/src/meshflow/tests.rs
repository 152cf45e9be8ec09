use proptest::prelude::*;

use super::*;

/// A smooth, textured test image: sums of sines, `channels` channels.
fn texture(w: u32, h: u32, channels: usize, shift: impl Fn(f32, f32) -> (f32, f32)) -> Features {
    let n = (w * h) as usize;
    let mut data = Vec::with_capacity(n * channels);
    for i in 0..n {
        let (x, y) = ((i % w as usize) as f32, (i / w as usize) as f32);
        let (sx, sy) = shift(x, y);
        let (x, y) = (x + sx, y + sy);
        for c in 0..channels {
            let c = c as f32;
            data.push(
                0.5 + 0.2 * (0.31 * x + 0.7 * c).sin() * (0.23 * y + 0.3).cos()
                    + 0.15 * (0.11 * x - 0.17 * y + c).sin()
                    + 0.1 * (0.53 * y + 0.05 * x).sin(),
            );
        }
    }
    Features {
        width: w,
        height: h,
        channels,
        data,
        valid: vec![true; n],
    }
}

fn mean_error(f: &MeshFlow, truth: impl Fn(f32, f32) -> (f32, f32), w: u32, margin: f32) -> f32 {
    let (mut sum, mut n) = (0.0f32, 0u32);
    for (i, d) in f.field.iter().enumerate() {
        let (x, y) = ((i % w as usize) as f32, (i / w as usize) as f32);
        let inside = x > margin && y > margin && x < w as f32 - margin && y < w as f32 - margin;
        if let (Some(d), true) = (d, inside) {
            let (tx, ty) = truth(x, y);
            sum += (d[0] - tx).hypot(d[1] - ty);
            n += 1;
        }
    }
    sum / n.max(1) as f32
}

#[test]
fn recovers_a_smooth_warp_on_a_lattice() {
    let w = 96;
    let truth = |x: f32, y: f32| (1.5 + 0.01 * y, -1.0 + 0.008 * x);
    let key = texture(w, w, 2, |_, _| (0.0, 0.0));
    // cur(p) = key(p + d(p)).
    let cur = texture(w, w, 2, truth);
    let mesh = UvMotionMesh::lattice(8);
    let f = mesh_flow(&key, &cur, &mesh, None, &MeshFlowParams::default()).expect("valid input");
    let err = mean_error(&f, truth, w, 6.0);
    assert!(err < 0.1, "mean endpoint error {err}");
}

#[test]
fn standing_still_stays_still() {
    let w = 64;
    let key = texture(w, w, 1, |_, _| (0.0, 0.0));
    let mesh = UvMotionMesh::lattice(6);
    let f = mesh_flow(&key, &key, &mesh, None, &MeshFlowParams::default()).expect("valid input");
    for d in &f.displacements {
        assert!(d[0].abs() < 1e-3 && d[1].abs() < 1e-3, "{d:?}");
    }
    assert!(f.residual.iter().flatten().all(|&r| r < 1e-8));
}

#[test]
fn a_start_near_the_answer_is_refined_and_far_motion_is_reached_from_it() {
    // 9 texels is out of reach from zero at two pyramid levels on this
    // texture; from a start 1.5 texels off it converges.
    let w = 96;
    let truth = |_: f32, _: f32| (9.0, 0.0);
    let key = texture(w, w, 1, |_, _| (0.0, 0.0));
    let cur = texture(w, w, 1, truth);
    let mesh = UvMotionMesh::lattice(4);
    let start = vec![[7.5, 0.5]; mesh.uvs.len()];
    let f = mesh_flow(&key, &cur, &mesh, Some(&start), &MeshFlowParams::default())
        .expect("valid input");
    assert!(mean_error(&f, truth, w, 12.0) < 0.1);
}

#[test]
fn vertices_no_texel_sees_follow_their_neighbours() {
    // The texture moves by (0.8, -0.5) where it has data (the left third);
    // the rest of the lattice sees nothing and must take the motion over
    // smoothly from there rather than stay at the zero start.
    let w = 64;
    let shift = |_: f32, _: f32| (0.8, -0.5);
    let mut key = texture(w, w, 1, |_, _| (0.0, 0.0));
    let mut cur = texture(w, w, 1, shift);
    for (i, (a, b)) in key.valid.iter_mut().zip(&mut cur.valid).enumerate() {
        *a = i % w as usize <= 20;
        *b = *a;
    }
    let mesh = UvMotionMesh::lattice(4);
    // Without the pull towards the (zero) start only the membrane decides
    // them; a stiff one averages over many seen vertices.
    let params = MeshFlowParams {
        pull: 0.0,
        smoothness: 2.0,
        ..MeshFlowParams::default()
    };
    let f = mesh_flow(&key, &cur, &mesh, None, &params).expect("valid input");
    // Bilinear interpolation of this texture biases the seen vertices by a
    // few hundredths; the unseen ones take over their motion.
    for d in &f.displacements {
        assert!(
            (d[0] - 0.8).abs() < 0.07 && (d[1] + 0.5).abs() < 0.07,
            "{d:?}"
        );
    }
}

#[test]
fn bad_inputs_are_refused() {
    let key = texture(16, 16, 1, |_, _| (0.0, 0.0));
    let other = texture(16, 8, 1, |_, _| (0.0, 0.0));
    let mesh = UvMotionMesh::lattice(2);
    let p = MeshFlowParams::default();
    assert!(matches!(
        mesh_flow(&key, &other, &mesh, None, &p),
        Err(MeshFlowError::Mismatch { .. })
    ));
    assert!(matches!(
        mesh_flow(&key, &key, &mesh, Some(&[[0.0; 2]]), &p),
        Err(MeshFlowError::Start { given: 1, .. })
    ));
    let bad = UvMotionMesh {
        uvs: vec![Vec2::ZERO; 2],
        tris: vec![[0, 1, 2]],
    };
    assert!(matches!(
        mesh_flow(&key, &key, &bad, None, &p),
        Err(MeshFlowError::BadTriangle { vertex: 2, .. })
    ));
    let mut nan = key.clone();
    nan.data[3] = f32::NAN;
    assert!(matches!(
        mesh_flow(&nan, &key, &mesh, None, &p),
        Err(MeshFlowError::BadImage { .. })
    ));
    let neg = MeshFlowParams {
        smoothness: -1.0,
        ..p
    };
    assert!(matches!(
        mesh_flow(&key, &key, &mesh, None, &neg),
        Err(MeshFlowError::Param(_))
    ));
}

#[test]
fn membrane_energy_of_an_affine_field_is_its_gradient_squared_times_area() {
    // For d(x, y) = (a x, 0) over the unit square in texels of a 10² grid,
    // ∫|∇d|² = a² · 100.
    let mesh = UvMotionMesh::lattice(3);
    let pat = solve::Pattern::of(&mesh);
    let k = solve::membrane(&mesh, 10, 10, &pat);
    let a = 0.2f32;
    let d: Vec<f32> = mesh.uvs.iter().map(|uv| a * uv.x * 10.0).collect();
    let mut energy = 0.0f32;
    for v in 0..mesh.uvs.len() {
        for s in pat_row(&pat, v) {
            energy += d[v] * k[s.0] * d[s.1];
        }
    }
    assert!((energy - a * a * 100.0).abs() < 1e-3, "{energy}");
}

fn pat_row(p: &solve::Pattern, v: usize) -> Vec<(usize, usize)> {
    p.row(v)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]

    /// Degenerate images (constant, all invalid, tiny) give finite
    /// displacements that stay at the start.
    #[test]
    fn degenerate_images_give_finite_motion(value in 0.0f32..1.0, valid in any::<bool>(), side in 1u32..12) {
        let n = (side * side) as usize;
        let f = Features { width: side, height: side, channels: 1, data: vec![value; n], valid: vec![valid; n] };
        let mesh = UvMotionMesh::lattice(2);
        let out = mesh_flow(&f, &f, &mesh, None, &MeshFlowParams::default()).expect("valid input");
        for d in &out.displacements {
            prop_assert!(d[0].is_finite() && d[1].is_finite());
            prop_assert!(d[0].abs() < 1e-3 && d[1].abs() < 1e-3);
        }
    }
}

#[test]
fn many_channels_match_as_few() {
    // Nothing limits the channel count: ten channels find the shift too.
    let w = 64;
    let truth = |_: f32, _: f32| (1.2, 0.7);
    let key = texture(w, w, 10, |_, _| (0.0, 0.0));
    let cur = texture(w, w, 10, truth);
    let mesh = UvMotionMesh::lattice(4);
    let f = mesh_flow(&key, &cur, &mesh, None, &MeshFlowParams::default()).expect("valid input");
    let err = mean_error(&f, truth, w, 6.0);
    assert!(err < 0.1, "mean endpoint error {err}");
}
