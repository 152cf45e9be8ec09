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

#[test]
fn cached_shading_terms_give_the_same_texels() {
    // A small closed box lit by two lights, one texel kind each way.
    let mut rng = crate::rng::Rng::new(11);
    let n = 400;
    let surface = SurfaceTexels {
        size: 20,
        position: (0..n)
            .map(|_| Vec3::new(rng.gauss(), rng.gauss(), rng.gauss()) * 0.3)
            .collect(),
        normal: (0..n)
            .map(|_| Vec3::new(rng.gauss(), rng.gauss(), rng.gauss()).normalize_or_zero())
            .collect(),
        kind: (0..n).map(|i| (i % 3) as u8).collect(),
    };
    let tris = [[0u32, 1, 2], [3, 4, 5]];
    let lighting = Lighting {
        ambient: 0.2,
        diffuse: 0.8,
        lights: vec![
            Light {
                direction: Vec3::new(0.3, 0.8, 0.5).normalize(),
                strength: 1.0,
            },
            Light {
                direction: Vec3::new(-0.6, 0.2, -0.7).normalize(),
                strength: 0.5,
            },
        ],
    };
    let shadows: Vec<ShadowMap> = lighting
        .lights
        .iter()
        .map(|l| ShadowMap::new(&surface.position, &tris, l.direction, Default::default()))
        .collect();
    let labels: Vec<u8> = (0..n).map(|i| (i % 4) as u8).collect();
    let detail: Vec<Vec3> = (0..n)
        .map(|_| Vec3::new(rng.gauss(), rng.gauss(), rng.gauss()) * 0.1)
        .collect();
    let materials: Vec<MaterialParams> = (0..4)
        .map(|k| MaterialParams {
            kd: Vec3::splat(0.2 * k as f32),
            is: 0.1 * k as f32,
            rho: 0.5 * k as f32,
        })
        .collect();
    let input = RelightInput {
        surface: &surface,
        labels: &labels,
        detail: &detail,
        materials: &materials,
        lighting: &lighting,
        shadows: &shadows,
        eye: Vec3::new(0.0, 1.0, 3.0),
    };
    let want = relight_texels(&input).expect("shade");
    let terms = ShadingTerms::new(&input).expect("terms");
    let got = terms
        .shade(&labels, &detail, &materials, &lighting)
        .expect("shade");
    assert_eq!(got.iter().filter(|t| t.is_none()).count(), n / 3 + 1);
    for (a, b) in want.iter().zip(&got) {
        match (a, b) {
            (Some(a), Some(b)) => assert!((*a - *b).abs().max_element() < 1e-6, "{a} vs {b}"),
            (None, None) => {}
            _ => panic!("coverage differs"),
        }
    }
    // Other materials: still the same as shading from scratch.
    let other: Vec<MaterialParams> = materials
        .iter()
        .map(|m| MaterialParams {
            kd: m.kd + 0.1,
            ..*m
        })
        .collect();
    let want = relight_texels(&RelightInput {
        materials: &other,
        ..input
    })
    .expect("shade");
    let got = terms
        .shade(&labels, &detail, &other, &lighting)
        .expect("shade");
    let close = |want: &[Option<Vec3>], got: &[Option<Vec3>], what: &str| {
        assert_eq!(want.len(), got.len());
        for (a, b) in want.iter().zip(got) {
            match (a, b) {
                (Some(a), Some(b)) => {
                    assert!((*a - *b).abs().max_element() < 1e-5, "{what}: {a} vs {b}");
                }
                (None, None) => {}
                _ => panic!("{what}: coverage differs"),
            }
        }
    };
    close(&want, &got, "other materials");
    // Other strengths (ambient, diffuse, each light): the same factors.
    let mut brighter = lighting.clone();
    brighter.ambient = 0.05;
    brighter.diffuse = 1.3;
    for (j, l) in brighter.lights.iter_mut().enumerate() {
        l.strength = 0.3 + 0.4 * j as f32;
    }
    let input2 = RelightInput {
        lighting: &brighter,
        ..input
    };
    let want = relight_texels(&input2).expect("shade");
    let got = terms
        .shade(&labels, &detail, &materials, &brighter)
        .expect("shade");
    close(&want, &got, "other strengths");
    // The 8-bit path is the linear one, encoded.
    let bytes = terms
        .shade_rgba8(&labels, &detail, &materials, &brighter)
        .expect("shade");
    let encoded: Vec<u8> = got
        .iter()
        .flat_map(|t| match t {
            Some(c) => [
                crate::color::encode_u8(c.x),
                crate::color::encode_u8(c.y),
                crate::color::encode_u8(c.z),
                255,
            ],
            None => [0; 4],
        })
        .collect();
    assert_eq!(bytes, encoded);
    // One light turned: only its factors are recomputed.
    let mut turned = lighting.clone();
    turned.lights[0].direction = Vec3::new(-0.3, 0.2, 0.9).normalize();
    let mut turned_shadows = shadows.clone();
    turned_shadows[0] = ShadowMap::new(
        &surface.position,
        &tris,
        turned.lights[0].direction,
        Default::default(),
    );
    let input3 = RelightInput {
        lighting: &turned,
        shadows: &turned_shadows,
        ..input
    };
    let mut updated = terms.clone();
    updated.update_light(&input3, 0).expect("update");
    assert_ne!(updated, terms, "the light turned");
    assert_eq!(updated, ShadingTerms::new(&input3).expect("terms"));
    assert_eq!(updated.lights[1..], terms.lights[1..], "other lights kept");
    close(
        &relight_texels(&input3).expect("shade"),
        &updated
            .shade(&labels, &detail, &materials, &turned)
            .expect("shade"),
        "turned light",
    );
    // A lighting with another number of lights is refused.
    let mut fewer = lighting.clone();
    fewer.lights.truncate(1);
    assert!(terms.shade(&labels, &detail, &materials, &fewer).is_err());
}
