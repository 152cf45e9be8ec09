//! The figure's materials: label, albedo and specular strength as analytic
//! functions of the surface parameters (part, s, t).
//!
//! Boundaries between materials follow wavy curves on the charts (never the
//! chart edges), and every material carries fine detail of a period of at
//! least 2 cm on the surface with moderate contrast, so 512² cameras at 3 m
//! resolve it and a texture built from them has something to get right.
//! Patterns that run around a part use a whole number of periods, so they
//! are continuous across the UV seam.

use std::f32::consts::TAU;

use glam::Vec3;

use crate::figure::{Kind, part_geom};

/// Material ids and names, as written to `scene.json`.
pub const MATERIALS: [(u8, &str); 5] = [
    (SKIN, "skin"),
    (HAIR, "hair"),
    (SHIRT, "shirt"),
    (TROUSERS, "trousers"),
    (SHOES, "shoes"),
];

const SKIN: u8 = 1;
const HAIR: u8 = 2;
const SHIRT: u8 = 3;
const TROUSERS: u8 = 4;
const SHOES: u8 = 5;

/// Integer hash (lowbias32 finaliser over a combined key): deterministic
/// per-cell randomness without an RNG.
fn hash3(a: u32, b: u32, c: u32) -> u32 {
    let mut h =
        a.wrapping_mul(0x9E37_79B1) ^ b.wrapping_mul(0x85EB_CA77) ^ c.wrapping_mul(0xC2B2_AE3D);
    h ^= h >> 16;
    h = h.wrapping_mul(0x7FEB_352D);
    h ^= h >> 15;
    h = h.wrapping_mul(0x846C_A68B);
    h ^= h >> 16;
    h
}

/// A hash mapped to [0, 1).
fn unit(h: u32) -> f32 {
    (h >> 8) as f32 / (1u32 << 24) as f32
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Whole number of periods of length `period` around a circumference.
fn around(circ: f32, period: f32) -> f32 {
    (circ / period).round().max(3.0)
}

/// Surface coordinates of a point in metres-ish units: the part's
/// circumference and length set the scale of s and t.
struct Site {
    part: usize,
    s: f32,
    t: f32,
    theta: f32,
    circ: f32,
    len: f32,
}

fn skin(p: &Site) -> Vec3 {
    let base = Vec3::new(0.70, 0.40, 0.26);
    // Freckles: at most one soft spot per 4 cm cell, centred well inside
    // it so that no spot is cut by a cell border. Spots are 1.4 to 2 cm
    // across, so 512² cameras at 3 m see them over several pixels.
    const CELL: f32 = 0.04;
    let n = around(p.circ, CELL);
    let x = p.s * n;
    let y = p.t * p.len / CELL;
    let (ix, iy) = (x.floor(), y.floor());
    let ixw = (ix as i64).rem_euclid(n as i64) as u32;
    let h = |k: u32| unit(hash3(p.part as u32 * 7 + k, ixw, iy as u32));
    let mut f = 0.0;
    if h(0) < 0.4 {
        let cx = 0.27 + 0.46 * h(1);
        let cy = 0.27 + 0.46 * h(2);
        let r = 0.18 + 0.08 * h(3);
        let d = ((x - ix - cx).powi(2) + (y - iy - cy).powi(2)).sqrt();
        f = 1.0 - smoothstep(0.35 * r, r, d);
    }
    // Freckles are darker and browner.
    base * (1.0 - 0.22 * f) * Vec3::new(1.0, 0.94, 0.90).lerp(Vec3::ONE, 1.0 - f)
}

fn hair(p: &Site) -> Vec3 {
    let base = Vec3::new(0.060, 0.034, 0.019);
    // Strands run along t; their phase wanders slowly so they are not ruled lines.
    let n = around(p.circ, 0.022);
    let wander = 0.3 * (TAU * p.t * p.len / 0.07 + 2.0 * (3.0 * p.theta).sin()).sin();
    let strand = 0.5 + 0.5 * (TAU * (p.s * n + wander)).cos();
    base * (0.82 + 0.36 * strand)
}

fn shirt(p: &Site) -> Vec3 {
    let base = Vec3::new(0.07, 0.16, 0.42);
    // Horizontal stripes, 3.2 cm apart, slightly wavy around the body.
    let y = p.t * p.len / 0.032 + 0.15 * (2.0 * p.theta).sin();
    let stripe = (TAU * y).sin();
    let light = Vec3::new(0.16, 0.24, 0.50);
    base.lerp(light, 0.5 + 0.5 * stripe) * (0.90 + 0.05 * stripe)
}

fn trousers(p: &Site) -> Vec3 {
    let base = Vec3::new(0.085, 0.11, 0.075);
    // Weave: a soft checker of threads, 2.4 cm period both ways.
    let n = around(p.circ, 0.024);
    let x = p.s * n;
    let y = p.t * p.len / 0.024;
    let weave = (TAU * x).sin() * (TAU * y).sin();
    base * (1.0 + 0.17 * weave)
}

fn shoes(p: &Site) -> Vec3 {
    // The feet's w axis points down, so sin θ > 0 is the underside.
    let down = p.theta.sin();
    let sole_edge = 0.55 + 0.04 * (TAU * p.t * p.len / 0.05).sin();
    if down > sole_edge {
        let grain = (TAU * p.t * p.len / 0.02).sin();
        return Vec3::new(0.72, 0.70, 0.64) * (1.0 + 0.06 * grain);
    }
    let base = Vec3::new(0.20, 0.09, 0.045);
    // Creases across the shoe that bend around it.
    let crease = (TAU * (p.t * p.len / 0.025 + 0.25 * (2.0 * p.theta).sin())).sin();
    base * (1.0 + 0.16 * crease)
}

/// Label, linear albedo and specular strength at surface parameters (s, t)
/// of `part` (s wraps around; t is clamped to [0, 1]). Unknown parts give
/// label 0 and black.
#[must_use]
pub fn material_at(part: usize, s: f32, t: f32) -> (u8, Vec3, f32) {
    let Some(geom) = part_geom(part) else {
        return (0, Vec3::ZERO, 0.0);
    };
    let def = geom.def;
    let s = if s.is_finite() {
        s.rem_euclid(1.0)
    } else {
        0.0
    };
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let site = Site {
        part,
        s,
        t,
        theta: TAU * s,
        circ: geom.circumference(),
        len: geom.len,
    };
    let th = site.theta;
    let label = match def.kind {
        Kind::Torso => {
            // The belt line is wavy on the chart: boundaries must not be chart-aligned.
            let belt = 0.25 + 0.03 * (2.0 * th + 0.4).sin() + 0.012 * (7.0 * th).sin();
            if t < belt { TROUSERS } else { SHIRT }
        }
        Kind::Neck | Kind::Forearm => SKIN,
        Kind::Head => {
            // The head's w axis points forward: the hairline is high at the
            // forehead and low at the nape.
            let hairline = 0.46 + 0.18 * th.sin() + 0.025 * (7.0 * th + 0.3).sin();
            if t > hairline { HAIR } else { SKIN }
        }
        Kind::UpperArm => {
            let sleeve = 0.50 + 0.06 * (th + 1.0).sin() + 0.02 * (5.0 * th).sin();
            if t < sleeve { SHIRT } else { SKIN }
        }
        Kind::Thigh | Kind::Shin => TROUSERS,
        Kind::Foot => SHOES,
    };
    let (albedo, specular) = match label {
        SKIN => (skin(&site), 0.08),
        HAIR => (hair(&site), 0.10),
        SHIRT => (shirt(&site), 0.04),
        TROUSERS => (trousers(&site), 0.02),
        _ => (shoes(&site), 0.15),
    };
    (label, albedo, specular)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_part_gets_its_materials() {
        let mut seen = [[false; 6]; 13];
        for (part, seen) in seen.iter_mut().enumerate() {
            for i in 0..64 {
                for j in 0..64 {
                    let (l, a, sp) = material_at(part, i as f32 / 64.0, (j as f32 + 0.5) / 64.0);
                    assert!((1..=5).contains(&l));
                    assert!(a.is_finite() && a.min_element() > 0.0 && a.max_element() < 0.8);
                    assert!((0.0..=0.2).contains(&sp));
                    seen[l as usize] = true;
                }
            }
        }
        assert!(
            seen[0][SHIRT as usize] && seen[0][TROUSERS as usize],
            "torso: shirt over trousers"
        );
        assert!(
            seen[2][HAIR as usize] && seen[2][SKIN as usize],
            "head: hair and face"
        );
        assert!(
            seen[3][SHIRT as usize] && seen[3][SKIN as usize],
            "upper arm: sleeve and skin"
        );
        assert!(seen[11][SHOES as usize] && !seen[11][SKIN as usize]);
        assert_eq!(material_at(13, 0.5, 0.5).0, 0);
    }

    #[test]
    fn patterns_are_continuous_across_the_seam() {
        for part in 0..13 {
            for j in 1..20 {
                let t = j as f32 / 20.0;
                let (la, a, _) = material_at(part, 1e-6, t);
                let (lb, b, _) = material_at(part, 1.0 - 1e-6, t);
                assert_eq!(la, lb);
                assert!(
                    (a - b).abs().max_element() < 0.01,
                    "part {part} t {t}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn detail_has_moderate_contrast() {
        // Over a patch of each material, albedo varies by 10..90 % of its mean.
        for (part, t0) in [(5usize, 0.4f32), (2, 0.85), (0, 0.6), (7, 0.4), (11, 0.3)] {
            let mut lum = Vec::new();
            for i in 0..200 {
                for j in 0..20 {
                    let (_, a, _) = material_at(part, i as f32 / 200.0, t0 + j as f32 * 0.01);
                    lum.push(a.element_sum());
                }
            }
            let mean = lum.iter().sum::<f32>() / lum.len() as f32;
            let (lo, hi) = lum
                .iter()
                .fold((f32::MAX, f32::MIN), |(l, h), &v| (l.min(v), h.max(v)));
            let c = (hi - lo) / mean;
            if part == 11 {
                // The white sole band is a deliberately strong step.
                assert!(c > 0.2, "part {part}: {c}");
            } else {
                assert!(c > 0.1 && c < 0.9, "part {part}: contrast {c}");
            }
        }
    }
}
