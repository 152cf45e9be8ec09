//! Region fills: [`flood_fill`] over texels of similar guide colour and
//! [`fill_polygon`] for lasso outlines (even-odd rule), plus the colour
//! tolerance test and the scanline region search that the snapping brush
//! shares with the flood fill. Both fills end in one [`LabelEdit`] that
//! honours the locks.

use glam::{DVec2, Vec2};
use image::RgbaImage;

use super::edit::{LabelEdit, Rect, read_rect};
use super::{Locks, PaintError, check_map, check_size};
use crate::labels::LabelMap;

pub(super) fn check_tolerance(t: f32) -> Result<(), PaintError> {
    if (0.0..=1.0).contains(&t) {
        Ok(())
    } else {
        Err(PaintError::Tolerance(t))
    }
}

/// The largest 8-bit channel difference `d` within colour tolerance `t`
/// (0..=1), i.e. `d / 255 ≤ t`. The small allowance keeps a tolerance of
/// exactly k/255, which f32 cannot hold exactly, inclusive of k.
pub(super) fn tolerance_steps(t: f32) -> u8 {
    (t * 255.0 + 1e-3).floor().clamp(0.0, 255.0) as u8
}

/// True when guide texel `i` has data and each of its colour channels is
/// within `tol` (8-bit steps) of `reference`.
#[inline]
pub(super) fn similar(guide: &[u8], i: usize, reference: [u8; 3], tol: u8) -> bool {
    match guide.get(4 * i..4 * i + 4) {
        Some(&[r, g, b, a]) => {
            a != 0
                && r.abs_diff(reference[0]) <= tol
                && g.abs_diff(reference[1]) <= tol
                && b.abs_diff(reference[2]) <= tol
        }
        _ => false,
    }
}

/// The 4-connected region around `seed` inside `area` of texels for which
/// `ok` holds (the seed itself is taken as given), as disjoint half-open row
/// spans `(row, x0, x1)`.
///
/// Scanline order tests each texel about three times in all, where a
/// texel-by-texel search would push and pop every one of them; `ok` must
/// not change while the fill runs.
pub(super) fn scan_fill(
    area: Rect,
    seed: (u32, u32),
    mut ok: impl FnMut(u32, u32) -> bool,
) -> Vec<(u32, u32, u32)> {
    let mut spans = Vec::new();
    if !area.contains(seed.0, seed.1) {
        return spans;
    }
    let aw = area.width() as usize;
    let bit = |x: u32, y: u32| (y - area.y0) as usize * aw + (x - area.x0) as usize;
    let mut seen = vec![0u64; area.area().div_ceil(64)];
    let is_seen =
        |seen: &[u64], k: usize| seen.get(k / 64).is_some_and(|w| w & (1 << (k % 64)) != 0);
    let mut stack = vec![seed];
    while let Some((x, y)) = stack.pop() {
        if is_seen(&seen, bit(x, y)) {
            continue;
        }
        let mut l = x;
        while l > area.x0 && !is_seen(&seen, bit(l - 1, y)) && ok(l - 1, y) {
            l -= 1;
        }
        let mut r = x + 1;
        while r < area.x1 && !is_seen(&seen, bit(r, y)) && ok(r, y) {
            r += 1;
        }
        for k in bit(l, y)..bit(l, y) + (r - l) as usize {
            if let Some(word) = seen.get_mut(k / 64) {
                *word |= 1 << (k % 64);
            }
        }
        spans.push((y, l, r));
        // One seed per run of fillable texels in the rows above and below.
        for ny in [y.checked_sub(1), y.checked_add(1)].into_iter().flatten() {
            if ny < area.y0 || ny >= area.y1 {
                continue;
            }
            let mut in_run = false;
            for nx in l..r {
                let free = !is_seen(&seen, bit(nx, ny)) && ok(nx, ny);
                if free && !in_run {
                    stack.push((nx, ny));
                }
                in_run = free;
            }
        }
    }
    spans
}

/// Sets the texels of `spans` (disjoint `(row, x0, x1)` inside the map) to
/// `material`, except locked ones, and returns the edit.
fn apply_spans(
    map: &mut LabelMap,
    spans: &[(u32, u32, u32)],
    material: u8,
    locks: &Locks,
) -> LabelEdit {
    let w = map.width as usize;
    let changes = |id: u8| id != material && !locks[id as usize];
    let row_of =
        |y: u32, x0: u32, x1: u32| y as usize * w + x0 as usize..y as usize * w + x1 as usize;
    let mut rect = Rect::empty();
    for &(y, x0, x1) in spans {
        let Some(row) = map.ids.get(row_of(y, x0, x1)) else {
            continue;
        };
        let first = row.iter().position(|&id| changes(id));
        let last = row.iter().rposition(|&id| changes(id));
        if let (Some(a), Some(b)) = (first, last) {
            rect = rect.union(Rect::new(x0 + a as u32, y, x0 + b as u32 + 1, y + 1));
        }
    }
    if rect.is_empty() {
        return LabelEdit::empty();
    }
    let before = read_rect(map, rect);
    for &(y, x0, x1) in spans {
        if let Some(row) = map.ids.get_mut(row_of(y, x0, x1)) {
            for id in row.iter_mut().filter(|id| changes(**id)) {
                *id = material;
            }
        }
    }
    let after = read_rect(map, rect);
    LabelEdit {
        rect,
        before,
        after,
    }
}

/// Fills the 4-connected region around `seed` (column, row) of texels whose
/// guide has data (alpha ≠ 0) and whose colour is within `tolerance` of the
/// seed's colour, with `material`.
///
/// Locked texels are neither changed nor crossed. A seed without guide data
/// (alpha 0) or on a locked texel, or a locked `material`, fills nothing.
pub fn flood_fill(
    map: &mut LabelMap,
    guide: &RgbaImage,
    seed: (u32, u32),
    tolerance: f32,
    material: u8,
    locks: &Locks,
) -> Result<LabelEdit, PaintError> {
    check_tolerance(tolerance)?;
    check_map(map)?;
    check_size("guide image", map, guide.width(), guide.height())?;
    let (w, h) = (map.width, map.height);
    let (sx, sy) = seed;
    if sx >= w || sy >= h {
        return Err(PaintError::SeedOutOfBounds {
            x: sx,
            y: sy,
            width: w,
            height: h,
        });
    }
    let g = guide.as_raw();
    let s = sy as usize * w as usize + sx as usize;
    let Some(px) = g.get(4 * s..4 * s + 4) else {
        return Ok(LabelEdit::empty());
    };
    if locks[material as usize] || px[3] == 0 || locks[map.ids[s] as usize] {
        return Ok(LabelEdit::empty());
    }
    let reference = [px[0], px[1], px[2]];
    let tol = tolerance_steps(tolerance);
    let wu = w as usize;
    let ids = &map.ids;
    let spans = scan_fill(Rect::full(w, h), (sx, sy), |x, y| {
        let i = y as usize * wu + x as usize;
        ids.get(i).is_some_and(|&id| !locks[id as usize]) && similar(g, i, reference, tol)
    });
    Ok(apply_spans(map, &spans, material, locks))
}

/// x where edge `p → q` crosses the horizontal line at `y` (p.y ≠ q.y).
#[inline]
fn crossing_x(p: DVec2, q: DVec2, y: f64) -> f64 {
    p.x + (y - p.y) * (q.x - p.x) / (q.y - p.y)
}

/// Fills with `material` the texels whose centre lies inside `polygon`
/// (continuous texel coordinates, closed implicitly) by the even-odd rule,
/// so self-intersecting lasso outlines fill their odd-crossing parts.
///
/// A centre exactly on a left or top edge counts as inside, on a right or
/// bottom edge as outside, so polygons sharing an edge never both fill a
/// texel. Parts outside the map are clipped; locked texels keep their ids.
pub fn fill_polygon(
    map: &mut LabelMap,
    polygon: &[Vec2],
    material: u8,
    locks: &Locks,
) -> Result<LabelEdit, PaintError> {
    if polygon.len() < 3 {
        return Err(PaintError::TooFewPoints(polygon.len()));
    }
    if let Some((index, p)) = polygon.iter().enumerate().find(|(_, p)| !p.is_finite()) {
        return Err(PaintError::PolygonPoint {
            index,
            x: p.x,
            y: p.y,
        });
    }
    check_map(map)?;
    if locks[material as usize] || map.width == 0 || map.height == 0 {
        return Ok(LabelEdit::empty());
    }
    let pts: Vec<DVec2> = polygon
        .iter()
        .map(|p| DVec2::new(f64::from(p.x), f64::from(p.y)))
        .collect();
    let (ymin, ymax) = pts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.y), hi.max(p.y))
        });
    // Rows whose centre i + 0.5 lies in [ymin, ymax).
    let hf = f64::from(map.height);
    let i0 = (ymin - 0.5).ceil().clamp(0.0, hf) as u32;
    let i1 = (ymax - 0.5).ceil().clamp(0.0, hf) as u32;
    let wf = f64::from(map.width);
    let mut xs: Vec<f64> = Vec::new();
    let mut spans = Vec::new();
    for i in i0..i1 {
        let y = f64::from(i) + 0.5;
        xs.clear();
        for (&p, &q) in pts.iter().zip(pts.iter().cycle().skip(1)) {
            // Half-open in y, so a vertex on the scanline is counted once.
            if (p.y <= y) != (q.y <= y) {
                xs.push(crossing_x(p, q, y));
            }
        }
        xs.sort_unstable_by(f64::total_cmp);
        for pair in xs.chunks_exact(2) {
            // Columns whose centre j + 0.5 lies in [pair[0], pair[1]).
            let j0 = (pair[0] - 0.5).ceil().clamp(0.0, wf) as u32;
            let j1 = (pair[1] - 0.5).ceil().clamp(0.0, wf) as u32;
            if j0 < j1 {
                spans.push((i, j0, j1));
            }
        }
    }
    Ok(apply_spans(map, &spans, material, locks))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::paint::test_support::{
        H, NO_LOCKS, W, centre, point, reference_region, scene, two_tone, within,
    };
    use proptest::prelude::*;

    /// Even-odd test of one point by crossing count: the simple reference
    /// the scanline fill is checked against.
    fn inside_even_odd(poly: &[Vec2], pt: DVec2) -> bool {
        let mut inside = false;
        for k in 0..poly.len() {
            let p = poly[k].as_dvec2();
            let q = poly[(k + 1) % poly.len()].as_dvec2();
            if (p.y <= pt.y) != (q.y <= pt.y) && pt.x >= crossing_x(p, q, pt.y) {
                inside = !inside;
            }
        }
        inside
    }

    #[test]
    fn flood_fill_stops_at_colour_edge_and_fills_region_completely() {
        // Left part has a gentle gradient (within tolerance of the seed).
        let mut guide = two_tone(20, 10, 12, [100, 100, 100], [160, 100, 100]);
        for x in 0..12 {
            for y in 0..10 {
                guide.put_pixel(x, y, image::Rgba([100 + x as u8, 100, 100, 255]));
            }
        }
        let mut map = LabelMap::new(20, 10);
        let e = flood_fill(&mut map, &guide, (3, 4), 0.08, 6, &NO_LOCKS).expect("fill");
        for y in 0..10 {
            for x in 0..20 {
                assert_eq!(map.ids[y * 20 + x], if x < 12 { 6 } else { 0 }, "({x},{y})");
            }
        }
        assert_eq!(e.rect, Rect::new(0, 0, 12, 10));
        assert_eq!(e.changed_texels(), 120);
        // Refilling changes nothing.
        let again = flood_fill(&mut map, &guide, (0, 0), 0.08, 6, &NO_LOCKS).expect("fill");
        assert!(again.is_empty() && again.rect.is_empty());
        // The tolerance is measured from the seed, not from neighbour to neighbour.
        let mut map = LabelMap::new(20, 10);
        flood_fill(&mut map, &guide, (0, 0), 5.5 / 255.0, 6, &NO_LOCKS).expect("fill");
        assert_eq!(&map.ids[..8], &[6, 6, 6, 6, 6, 6, 0, 0]);
        // A tolerance of exactly 5/255 includes a difference of 5.
        let mut map = LabelMap::new(20, 10);
        flood_fill(&mut map, &guide, (0, 0), 5.0 / 255.0, 6, &NO_LOCKS).expect("fill");
        assert_eq!(&map.ids[..8], &[6, 6, 6, 6, 6, 6, 0, 0]);
    }

    #[test]
    fn flood_fill_edge_cases() {
        let mut guide = two_tone(8, 8, 8, [50, 50, 50], [0; 3]);
        for y in 0..8 {
            // Column 3 has no data and is not crossed.
            guide.put_pixel(3, y, image::Rgba([50, 50, 50, 0]));
        }
        let mut map = LabelMap::new(8, 8);
        let mut locks = NO_LOCKS;
        locks[7] = true;
        map.ids[8 * 5] = 7;
        flood_fill(&mut map, &guide, (0, 0), 0.0, 2, &locks).expect("fill");
        for y in 0..8 {
            for x in 0..8 {
                let want = match (x, y) {
                    (0, 5) => 7,
                    (0..=2, _) => 2,
                    _ => 0,
                };
                assert_eq!(map.ids[y * 8 + x], want, "({x},{y})");
            }
        }
        let e = flood_fill(&mut map, &guide, (3, 3), 0.5, 2, &locks).expect("alpha 0 seed");
        assert!(e.is_empty());
        assert_eq!(
            flood_fill(&mut map, &guide, (8, 0), 0.1, 2, &locks),
            Err(PaintError::SeedOutOfBounds {
                x: 8,
                y: 0,
                width: 8,
                height: 8
            })
        );
        let small = RgbaImage::new(4, 8);
        assert!(matches!(
            flood_fill(&mut map, &small, (0, 0), 0.1, 2, &locks),
            Err(PaintError::SizeMismatch { got_width: 4, .. })
        ));
        assert!(matches!(
            flood_fill(&mut map, &guide, (0, 0), f32::NAN, 2, &locks),
            Err(PaintError::Tolerance(t)) if t.is_nan()
        ));
    }

    #[test]
    fn polygon_fill_of_square_fills_exactly_centres_inside() {
        for (x0, y0, x1, y1) in [
            (2.0, 3.0, 7.0, 9.0),
            (1.6, 2.4, 6.5, 5.5),
            (-4.0, -4.0, 3.2, 2.7),
        ] {
            let mut map = LabelMap::new(12, 12);
            let sq = [
                Vec2::new(x0, y0),
                Vec2::new(x1, y0),
                Vec2::new(x1, y1),
                Vec2::new(x0, y1),
            ];
            let e = fill_polygon(&mut map, &sq, 1, &NO_LOCKS).expect("fill");
            let mut n = 0;
            for y in 0..12u32 {
                for x in 0..12u32 {
                    let c = centre(x, y);
                    // Left/top edges inclusive, right/bottom exclusive.
                    let inside = c.x >= f64::from(x0)
                        && c.x < f64::from(x1)
                        && c.y >= f64::from(y0)
                        && c.y < f64::from(y1);
                    n += usize::from(inside);
                    assert_eq!(map.ids[(y * 12 + x) as usize] == 1, inside, "({x},{y})");
                }
            }
            assert_eq!(e.changed_texels(), n);
        }
        // Integer corners: exactly the texels (2..7) × (3..9).
        let mut map = LabelMap::new(12, 12);
        let sq = [
            Vec2::new(2.0, 3.0),
            Vec2::new(7.0, 3.0),
            Vec2::new(7.0, 9.0),
            Vec2::new(2.0, 9.0),
        ];
        let e = fill_polygon(&mut map, &sq, 1, &NO_LOCKS).expect("fill");
        assert_eq!(e.rect, Rect::new(2, 3, 7, 9));
        assert_eq!(e.changed_texels(), 30);
    }

    #[test]
    fn polygon_fill_uses_even_odd_rule() {
        // A pentagram: its five points are inside, its centre pentagon is not.
        let pts: Vec<Vec2> = (0..5)
            .map(|k| {
                let a =
                    std::f32::consts::TAU * (k as f32 * 2.0) / 5.0 - std::f32::consts::FRAC_PI_2;
                Vec2::new(20.0, 20.0) + 18.0 * Vec2::new(a.cos(), a.sin())
            })
            .collect();
        let mut map = LabelMap::new(40, 40);
        fill_polygon(&mut map, &pts, 1, &NO_LOCKS).expect("fill");
        assert_eq!(map.ids[20 * 40 + 20], 0, "centre is crossed twice");
        assert_eq!(map.ids[5 * 40 + 20], 1, "top point");
        assert_eq!(map.ids[0], 0);
        assert_eq!(
            fill_polygon(&mut map, &pts[..2], 1, &NO_LOCKS),
            Err(PaintError::TooFewPoints(2))
        );
        let bad = [Vec2::ZERO, Vec2::new(f32::INFINITY, 1.0), Vec2::ONE];
        assert!(matches!(
            fill_polygon(&mut map, &bad, 1, &NO_LOCKS),
            Err(PaintError::PolygonPoint { index: 1, .. })
        ));
    }

    proptest! {
        #[test]
        fn polygon_fill_matches_per_texel_even_odd_reference(
            points in prop::collection::vec(point(6.0), 3..12),
        ) {
            let mut map = LabelMap::new(W, H);
            fill_polygon(&mut map, &points, 1, &NO_LOCKS).expect("fill");
            for y in 0..H {
                for x in 0..W {
                    let want = inside_even_odd(&points, centre(x, y));
                    prop_assert_eq!(map.ids[(y * W + x) as usize] == 1, want, "({}, {})", x, y);
                }
            }
        }

        #[test]
        fn flood_fill_matches_texel_by_texel_reference(
            (map, guide) in scene(),
            seed in (0..W, 0..H),
            tolerance in (0u8..150).prop_map(|k| (f32::from(k) + 0.5) / 255.0),
            material in 0u8..5,
            locked in prop::array::uniform5(any::<bool>()),
        ) {
            let mut locks = NO_LOCKS;
            locks[..5].copy_from_slice(&locked);
            let mut want = map.clone();
            let sp = guide.get_pixel(seed.0, seed.1).0;
            let free = |x: u32, y: u32| !locks[map.ids[(y * W + x) as usize] as usize];
            if !locks[material as usize] && sp[3] != 0 && free(seed.0, seed.1) {
                let reference = [sp[0], sp[1], sp[2]];
                for (x, y) in reference_region(seed, |x, y| free(x, y) && within(&guide, x, y, reference, tolerance)) {
                    want.ids[(y * W + x) as usize] = material;
                }
            }
            let mut got = map.clone();
            flood_fill(&mut got, &guide, seed, tolerance, material, &locks).expect("fill");
            prop_assert_eq!(got, want);
        }
    }
}
