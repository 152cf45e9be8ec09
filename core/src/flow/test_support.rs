//! Fixtures shared by the flow's unit tests: a smooth random texture that
//! can be sampled anywhere (so shifted copies are exact), images rendered
//! from it, known flows and their scoring, and the planes of one pyramid
//! level.

use std::borrow::Cow;

use super::pyramid::Plane;
use super::{Flow, Gray, endpoint_error};
use crate::rng::Rng;

/// A smooth random texture: sinusoids with wavelengths 6..64 texels and
/// a 1/f spectrum, in about [0.1, 0.9], defined everywhere so it can be
/// sampled at sub-texel offsets exactly.
pub(super) struct Texture(Vec<[f32; 4]>);
impl Texture {
    pub(super) fn new(seed: u64) -> Texture {
        let mut r = Rng::new(seed);
        let mut waves: Vec<[f32; 4]> = (0..24)
            .map(|_| {
                let lambda = 6.0 * (64.0f32 / 6.0).powf(r.next_f32());
                let th = r.range_f32(0.0, std::f32::consts::TAU);
                let k = std::f32::consts::TAU / lambda;
                [
                    k * th.cos(),
                    k * th.sin(),
                    r.range_f32(0.0, std::f32::consts::TAU),
                    lambda,
                ]
            })
            .collect();
        let total: f32 = waves.iter().map(|w| w[3]).sum();
        for w in &mut waves {
            w[3] *= 0.8 / total;
        }
        Texture(waves)
    }
    pub(super) fn at(&self, x: f32, y: f32) -> f32 {
        0.5 + self
            .0
            .iter()
            .map(|w| w[3] * (w[0] * x + w[1] * y + w[2]).sin())
            .sum::<f32>()
    }
}

pub(super) fn render(w: u32, h: u32, mut f: impl FnMut(f32, f32) -> f32) -> Gray {
    let data = (0..w * h)
        .map(|i| f((i % w) as f32, (i / w) as f32))
        .collect();
    Gray {
        width: w,
        height: h,
        data,
    }
}

pub(super) fn all(n: u32) -> Vec<bool> {
    vec![true; n as usize]
}

pub(super) fn truth(w: u32, h: u32, f: impl Fn(f32, f32) -> [f32; 2]) -> Flow {
    Flow {
        width: w,
        height: h,
        uv: (0..w * h)
            .map(|i| f((i % w) as f32, (i / w) as f32))
            .collect(),
        confidence: vec![1.0; (w * h) as usize],
    }
}

/// Texels at least `m` from the border whose true target is also.
pub(super) fn interior(t: &Flow, m: f32) -> Vec<bool> {
    let (w, h) = (t.width as f32, t.height as f32);
    t.uv.iter()
        .enumerate()
        .map(|(i, d)| {
            let (x, y) = ((i as u32 % t.width) as f32, (i as u32 / t.width) as f32);
            let inside = |x: f32, y: f32| x >= m && y >= m && x <= w - 1.0 - m && y <= h - 1.0 - m;
            inside(x, y) && inside(x + d[0], y + d[1])
        })
        .collect()
}

pub(super) fn translated(n: u32, d: [f32; 2], gain: f32, offset: f32) -> (Gray, Gray, Flow) {
    let tex = Texture::new(7);
    let a = render(n, n, |x, y| tex.at(x, y));
    let b = render(n, n, |x, y| gain * tex.at(x - d[0], y - d[1]) + offset);
    (a, b, truth(n, n, |_, _| d))
}

pub(super) fn epe(f: &Flow, t: &Flow, margin: f32) -> f64 {
    let m = interior(t, margin);
    endpoint_error(f, t, Some(&m)).expect("valid test input")
}

pub(super) fn planes(
    a: &Gray,
    b: &Gray,
    av: Vec<bool>,
    bv: Vec<bool>,
) -> (Plane<'static>, Plane<'static>) {
    let (w, h) = (a.width as usize, a.height as usize);
    let plane = |g: &Gray, m: Vec<bool>| Plane {
        w,
        h,
        v: Cow::Owned(g.data.clone()),
        m: Cow::Owned(m),
    };
    (plane(a, av), plane(b, bv))
}
