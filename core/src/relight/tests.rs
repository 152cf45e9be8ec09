use glam::Vec3;
use proptest::prelude::*;

use super::*;
use crate::shading::{PhongParams, phong};

fn sample_lighting(dir: Vec3) -> Lighting {
    let p = PhongParams::default();
    Lighting {
        ambient: p.ambient,
        diffuse: p.diffuse,
        lights: vec![Light {
            direction: dir,
            strength: 1.0,
        }],
    }
}

#[test]
fn one_light_is_the_samples_phong() {
    let mut rng = crate::rng::Rng::new(7);
    let p = PhongParams::default();
    let unit = |rng: &mut crate::rng::Rng| {
        Vec3::new(rng.gauss(), rng.gauss(), rng.gauss()).normalize_or_zero()
    };
    for _ in 0..500 {
        let (n, l) = (unit(&mut rng), unit(&mut rng));
        let eye = unit(&mut rng) * 3.0;
        let kd = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
        let is = rng.next_f32() * 0.2;
        let lit = rng.next_f32();
        let m = MaterialParams { kd, is, rho: 0.0 };
        let got = shade(
            &m,
            Vec3::ZERO,
            n,
            Vec3::ZERO,
            eye,
            &sample_lighting(l),
            &[lit],
        );
        let want = phong(kd, is, n, l, eye.normalize(), lit, &p);
        assert!((got - want).abs().max_element() < 1e-5, "{got} vs {want}");
    }
}

#[test]
fn degenerate_inputs_give_defined_values() {
    let l = sample_lighting(Vec3::Y);
    let m = MaterialParams {
        kd: Vec3::splat(0.5),
        is: 0.3,
        rho: 1.0,
    };
    // Zero normal: ambient only.
    let c = shade(&m, Vec3::ZERO, Vec3::ZERO, Vec3::ZERO, Vec3::Z, &l, &[1.0]);
    assert!((c - Vec3::splat(0.5 * l.ambient)).abs().max_element() < 1e-6);
    // Light in the tangent plane: ambient only.
    let c = shade(
        &m,
        Vec3::ZERO,
        Vec3::Z,
        Vec3::ZERO,
        Vec3::Z,
        &sample_lighting(Vec3::X),
        &[1.0],
    );
    assert!((c - Vec3::splat(0.5 * l.ambient)).abs().max_element() < 1e-6);
    // Detail darker than the albedo: clamped at black, plus specular.
    let c = shade(
        &m,
        Vec3::splat(-2.0),
        Vec3::Y,
        Vec3::ZERO,
        Vec3::Y,
        &l,
        &[1.0],
    );
    assert!((c - Vec3::splat(0.3)).abs().max_element() < 1e-6, "{c}");
    // NaN anywhere: still finite.
    let bad = MaterialParams {
        kd: Vec3::NAN,
        is: f32::NAN,
        rho: f32::INFINITY,
    };
    assert!(
        shade(
            &bad,
            Vec3::NAN,
            Vec3::NAN,
            Vec3::NAN,
            Vec3::NAN,
            &l,
            &[f32::NAN],
        )
        .is_finite()
    );
}

#[test]
fn open_sheets_face_the_viewer() {
    let n = facing_normal(KIND_OPEN, Vec3::Z, Vec3::ZERO, -Vec3::Z);
    assert_eq!(n, -Vec3::Z);
    assert_eq!(
        facing_normal(KIND_SURFACE, Vec3::Z, Vec3::ZERO, -Vec3::Z),
        Vec3::Z
    );
}

proptest! {
    #[test]
    fn output_is_finite_and_non_negative_for_finite_input(
        kd in prop::array::uniform3(-10.0f32..10.0),
        detail in prop::array::uniform3(-10.0f32..10.0),
        n in prop::array::uniform3(-1.0f32..1.0),
        l in prop::array::uniform3(-1.0f32..1.0),
        eye in prop::array::uniform3(-5.0f32..5.0),
        is in -1.0f32..2.0,
        rho in -3.0f32..3.0,
        lit in -1.0f32..2.0,
    ) {
        let m = MaterialParams { kd: Vec3::from_array(kd), is, rho };
        let c = shade(
            &m,
            Vec3::from_array(detail),
            Vec3::from_array(n),
            Vec3::ZERO,
            Vec3::from_array(eye),
            &sample_lighting(Vec3::from_array(l)),
            &[lit],
        );
        prop_assert!(c.is_finite());
        prop_assert!(c.min_element() >= 0.0);
    }
}
