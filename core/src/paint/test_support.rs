//! Fixtures shared by the painting unit tests: whole strokes, map
//! differences, guide images, and the proptest strategies that draw a small
//! scene (map and guide) and an operation of any kind to run on it.

use glam::{DVec2, Vec2};
use image::RgbaImage;
use proptest::prelude::*;

use super::{
    BrushMode, BrushParams, LabelEdit, Locks, MIN_SPACING, Rect, Stroke, fill_polygon, flood_fill,
};
use crate::labels::LabelMap;

pub(super) const NO_LOCKS: Locks = [false; 256];

/// Runs a whole stroke through `points`.
pub(super) fn stroke(
    map: &mut LabelMap,
    material: u8,
    params: BrushParams,
    mode: BrushMode,
    locks: &Locks,
    guide: Option<&RgbaImage>,
    points: &[Vec2],
) -> LabelEdit {
    let mut s = Stroke::begin(map, material, params, mode).expect("begin");
    for &p in points {
        s.add_point(map, locks, guide, p).expect("point");
    }
    s.finish(map)
}

/// Texels (x, y) whose id differs between two maps.
pub(super) fn diff(a: &LabelMap, b: &LabelMap) -> Vec<(u32, u32)> {
    (0..a.ids.len())
        .filter(|&i| a.ids[i] != b.ids[i])
        .map(|i| ((i % a.width as usize) as u32, (i / a.width as usize) as u32))
        .collect()
}

pub(super) fn bbox(texels: &[(u32, u32)]) -> Rect {
    let mut r = Rect::empty();
    for &(x, y) in texels {
        r.include(x, y);
    }
    r
}

/// Guide with colour `left` for columns < `edge`, `right` from there on.
pub(super) fn two_tone(w: u32, h: u32, edge: u32, left: [u8; 3], right: [u8; 3]) -> RgbaImage {
    RgbaImage::from_fn(w, h, |x, _| {
        let c = if x < edge { left } else { right };
        image::Rgba([c[0], c[1], c[2], 255])
    })
}

pub(super) fn centre(x: u32, y: u32) -> DVec2 {
    DVec2::new(f64::from(x) + 0.5, f64::from(y) + 0.5)
}

#[derive(Debug, Clone)]
pub(super) enum Op {
    Stroke {
        material: u8,
        params: BrushParams,
        mode: BrushMode,
        points: Vec<Vec2>,
    },
    Flood {
        seed: (u32, u32),
        tolerance: f32,
        material: u8,
    },
    Polygon {
        points: Vec<Vec2>,
        material: u8,
    },
}

pub(super) const W: u32 = 20;
pub(super) const H: u32 = 16;

pub(super) fn point(range: f32) -> impl Strategy<Value = Vec2> {
    (-range..range + W as f32, -range..range + H as f32).prop_map(|(x, y)| Vec2::new(x, y))
}

pub(super) fn params() -> impl Strategy<Value = BrushParams> {
    (0.2f32..10.0, 0.0f32..=1.0, MIN_SPACING..2.0).prop_map(|(radius, hardness, spacing)| {
        BrushParams {
            radius,
            hardness,
            spacing,
        }
    })
}

pub(super) fn mode() -> impl Strategy<Value = BrushMode> {
    prop_oneof![
        Just(BrushMode::Paint),
        Just(BrushMode::Erase),
        (0.0f32..=1.0).prop_map(|tolerance| BrushMode::Snap { tolerance }),
    ]
}

pub(super) fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        (
            0u8..5,
            params(),
            mode(),
            prop::collection::vec(point(12.0), 1..8)
        )
            .prop_map(|(material, params, mode, points)| Op::Stroke {
                material,
                params,
                mode,
                points
            }),
        (0..W, 0..H, 0.0f32..0.6, 0u8..5).prop_map(|(x, y, tolerance, material)| Op::Flood {
            seed: (x, y),
            tolerance,
            material
        }),
        (prop::collection::vec(point(6.0), 3..9), 0u8..5)
            .prop_map(|(points, material)| Op::Polygon { points, material }),
    ]
}

/// A map of ids 0..5 and a guide of three colours with holes (alpha 0).
pub(super) fn scene() -> impl Strategy<Value = (LabelMap, RgbaImage)> {
    (
        prop::collection::vec(0u8..5, (W * H) as usize),
        prop::collection::vec(0u8..4, (W * H) as usize),
    )
        .prop_map(|(ids, tones)| {
            const TONES: [[u8; 4]; 4] = [
                [200, 30, 30, 255],
                [30, 200, 30, 255],
                [190, 40, 30, 255],
                [0, 0, 0, 0],
            ];
            let raw: Vec<u8> = tones.iter().flat_map(|&t| TONES[t as usize]).collect();
            let guide = RgbaImage::from_raw(W, H, raw).expect("size");
            (
                LabelMap {
                    width: W,
                    height: H,
                    ids,
                },
                guide,
            )
        })
}

pub(super) fn run(op: &Op, map: &mut LabelMap, guide: &RgbaImage, locks: &Locks) -> LabelEdit {
    match op {
        Op::Stroke {
            material,
            params,
            mode,
            points,
        } => stroke(map, *material, *params, *mode, locks, Some(guide), points),
        Op::Flood {
            seed,
            tolerance,
            material,
        } => flood_fill(map, guide, *seed, *tolerance, *material, locks).expect("fill"),
        Op::Polygon { points, material } => {
            fill_polygon(map, points, *material, locks).expect("polygon")
        }
    }
}

/// Texel-by-texel 4-connected search from `seed` over texels for which
/// `ok` holds: the simple reference of [`scan_fill`].
pub(super) fn reference_region(
    seed: (u32, u32),
    mut ok: impl FnMut(u32, u32) -> bool,
) -> Vec<(u32, u32)> {
    let mut seen = vec![false; (W * H) as usize];
    let mut out = Vec::new();
    let mut stack = vec![seed];
    seen[(seed.1 * W + seed.0) as usize] = true;
    while let Some((x, y)) = stack.pop() {
        out.push((x, y));
        for (dx, dy) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
            let (nx, ny) = (i64::from(x) + dx, i64::from(y) + dy);
            if nx < 0 || ny < 0 || nx >= i64::from(W) || ny >= i64::from(H) {
                continue;
            }
            let (nx, ny) = (nx as u32, ny as u32);
            let k = (ny * W + nx) as usize;
            if !seen[k] && ok(nx, ny) {
                seen[k] = true;
                stack.push((nx, ny));
            }
        }
    }
    out
}

pub(super) fn within(
    guide: &RgbaImage,
    x: u32,
    y: u32,
    reference: [u8; 3],
    tolerance: f32,
) -> bool {
    let p = guide.get_pixel(x, y).0;
    p[3] != 0 && (0..3).all(|k| f32::from(p[k].abs_diff(reference[k])) / 255.0 <= tolerance)
}
