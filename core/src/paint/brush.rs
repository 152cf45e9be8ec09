//! Brush strokes: a [`Stroke`] places dabs along the pointer path, spaced
//! by a fraction of the radius, accumulates each texel's coverage in tiles
//! allocated only where the brush goes, and relabels a texel once it is
//! half covered; the snapping mode paints only the part of each dab that is
//! connected to its centre through similar guide colour. One stroke is one
//! undo step, its [`LabelEdit`] built from the ids the stroke first saw.

use glam::{DVec2, Vec2};
use image::RgbaImage;

use super::edit::{LabelEdit, Rect, read_rect};
use super::fill::{check_tolerance, scan_fill, similar, tolerance_steps};
use super::{Locks, PaintError, check_map, check_size};
use crate::labels::LabelMap;

/// Smallest accepted [`BrushParams::spacing`]: denser dabs change nothing
/// visible on a discrete label map but multiply the work.
pub const MIN_SPACING: f32 = 0.05;

/// Dabs are never placed closer than this many texels apart, whatever the
/// radius, so that a tiny brush dragged across the map stays cheap.
const MIN_STEP: f64 = 0.125;

/// Side of the square tiles in which a stroke keeps its coverage and the
/// texels' original ids; only tiles the brush touches are allocated.
const TILE: u32 = 64;

/// Brush shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BrushParams {
    /// Radius in texels; finite and above 0. Default 12.
    pub radius: f32,
    /// Fraction of the radius painted at full strength, 0..=1; strength
    /// then falls linearly to 0 at the radius. 1 is a hard disc. Default 0.8.
    pub hardness: f32,
    /// Distance between dabs along the stroke as a fraction of the radius;
    /// at least [`MIN_SPACING`]. Default 0.25.
    pub spacing: f32,
}

impl Default for BrushParams {
    fn default() -> Self {
        Self {
            radius: 12.0,
            hardness: 0.8,
            spacing: 0.25,
        }
    }
}

impl BrushParams {
    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), PaintError> {
        if !(self.radius.is_finite() && self.radius > 0.0) {
            return Err(PaintError::Radius(self.radius));
        }
        if !(0.0..=1.0).contains(&self.hardness) {
            return Err(PaintError::Hardness(self.hardness));
        }
        if !(self.spacing.is_finite() && self.spacing >= MIN_SPACING) {
            return Err(PaintError::Spacing(self.spacing));
        }
        Ok(())
    }
}

/// What a brush stroke writes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BrushMode {
    /// Writes the stroke's material.
    Paint,
    /// Writes 0 (no material).
    Erase,
    /// Edge-snapping paint: within each dab only the texels connected to the
    /// dab centre through similar guide colour are painted, so running the
    /// brush along a boundary fills up to the colour edge and not beyond.
    Snap {
        /// Colour tolerance (0..=1) against the guide colour at the dab centre.
        tolerance: f32,
    },
}

/// Columns (or rows) of the texels whose centre lies within `r` of `c` along
/// one axis, clipped to `0..n`; None when there are none.
fn texel_span(c: f64, r: f64, n: u32) -> Option<(u32, u32)> {
    let lo = (c - r - 0.5).ceil().max(0.0);
    let hi = (c + r - 0.5).floor().min(f64::from(n) - 1.0);
    // `as` saturates; both bounds are already inside 0..n here.
    (n > 0 && lo <= hi).then_some((lo as u32, hi as u32))
}

/// The parameter interval `[t0, t1]` of `a + dir·t, t ∈ [0, len]` inside the
/// box `[lo, hi]` (Liang–Barsky), or None.
fn clip_segment(a: DVec2, dir: DVec2, len: f64, lo: DVec2, hi: DVec2) -> Option<(f64, f64)> {
    let (mut t0, mut t1) = (0.0f64, len);
    for (p, d, l, h) in [(a.x, dir.x, lo.x, hi.x), (a.y, dir.y, lo.y, hi.y)] {
        if d == 0.0 {
            if p < l || p > h {
                return None;
            }
        } else {
            let (ta, tb) = ((l - p) / d, (h - p) / d);
            let (ta, tb) = if ta <= tb { (ta, tb) } else { (tb, ta) };
            t0 = t0.max(ta);
            t1 = t1.min(tb);
        }
    }
    (t0 <= t1).then_some((t0, t1))
}

/// Coverage and original ids of one tile of the map, for a stroke.
struct Tile {
    /// Accumulated dab strength per texel, saturating at 1.
    cov: Vec<f32>,
    /// Ids when the stroke first touched the tile (the undo record).
    orig: Vec<u8>,
}

/// A brush stroke in progress (one undo step per stroke).
///
/// Each dab at centre c with radius r gives every texel at distance d (texel
/// centre to c) the strength `s(d) = 1` for `d ≤ hardness·r`, falling
/// linearly to 0 at `d = r`. Labels are discrete, so the stroke accumulates
/// each texel's coverage (the sum of the strengths of all its dabs,
/// saturating at 1) and a texel takes the stroke's id once its coverage
/// reaches 0.5. A single soft dab therefore paints the disc
/// `d ≤ r·(1 + hardness)/2`, while overlapping dabs along a stroke fill in
/// further out; a hard brush (hardness 1) paints the disc `d ≤ r`.
///
/// Coverage is kept per 64×64 tile, allocated only where the brush goes, so
/// a stroke costs in proportion to the texels it touches, not the map size.
/// Dabs are spaced along the path by `spacing·radius` (at least 1/8 texel),
/// the distance carried over from one point to the next, so splitting a
/// straight drag into more pointer events paints the same texels. The last
/// dab may therefore fall up to one spacing short of the last point.
///
/// Nothing but the stroke may change the map between [`Stroke::begin`] and
/// [`Stroke::finish`]: the undo record is built from the ids the stroke saw.
pub struct Stroke {
    width: u32,
    height: u32,
    /// The id written: the material, or 0 when erasing.
    target: u8,
    mode: BrushMode,
    radius: f64,
    /// `hardness·radius`.
    inner: f64,
    /// Distance between dabs.
    step: f64,
    /// Snap tolerance in 8-bit steps.
    tol: u8,
    prev: Option<DVec2>,
    /// Path length since the last dab.
    since_last: f64,
    tiles_x: u32,
    tiles: Vec<Option<Tile>>,
    /// Union of everything changed so far.
    changed: Rect,
}

impl std::fmt::Debug for Stroke {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stroke")
            .field("target", &self.target)
            .field("mode", &self.mode)
            .field("radius", &self.radius)
            .field("prev", &self.prev)
            .field("changed", &self.changed)
            .field("tiles", &self.tiles.iter().filter(|t| t.is_some()).count())
            .finish_non_exhaustive()
    }
}

impl Stroke {
    /// Starts a stroke writing `material` (ignored when erasing) on `map`.
    pub fn begin(
        map: &LabelMap,
        material: u8,
        params: BrushParams,
        mode: BrushMode,
    ) -> Result<Stroke, PaintError> {
        params.validate()?;
        check_map(map)?;
        let tol = match mode {
            BrushMode::Snap { tolerance } => {
                check_tolerance(tolerance)?;
                tolerance_steps(tolerance)
            }
            BrushMode::Paint | BrushMode::Erase => 0,
        };
        let radius = f64::from(params.radius);
        let tiles_x = map.width.div_ceil(TILE);
        let tiles_y = map.height.div_ceil(TILE);
        let mut tiles = Vec::new();
        tiles.resize_with(tiles_x as usize * tiles_y as usize, || None);
        Ok(Stroke {
            width: map.width,
            height: map.height,
            target: if mode == BrushMode::Erase {
                0
            } else {
                material
            },
            mode,
            radius,
            inner: f64::from(params.hardness) * radius,
            step: (f64::from(params.spacing) * radius).max(MIN_STEP),
            tol,
            prev: None,
            since_last: 0.0,
            tiles_x,
            tiles,
            changed: Rect::empty(),
        })
    }

    /// Everything the stroke has changed so far.
    #[must_use]
    pub fn changed(&self) -> Rect {
        self.changed
    }

    /// Paints dabs from the previous point (none on the first call: just one
    /// dab) to `p` (texel coordinates, continuous: texel (i,j) has its centre
    /// at (j+0.5, i+0.5)), spaced by spacing·radius. Returns the texel
    /// rectangle that changed in this call (for partial redraw).
    ///
    /// `guide` is needed by [`BrushMode::Snap`] only; when given it must be
    /// the map's size. Points may lie anywhere, far outside the map too.
    pub fn add_point(
        &mut self,
        map: &mut LabelMap,
        locks: &Locks,
        guide: Option<&RgbaImage>,
        p: Vec2,
    ) -> Result<Rect, PaintError> {
        check_map(map)?;
        check_size("label map", map, self.width, self.height)?;
        if let Some(g) = guide {
            check_size("guide image", map, g.width(), g.height())?;
        }
        if !p.is_finite() {
            return Err(PaintError::Point { x: p.x, y: p.y });
        }
        let guide = match (self.mode, guide) {
            (BrushMode::Snap { .. }, None) => return Err(PaintError::NoGuide),
            (BrushMode::Snap { .. }, Some(g)) => Some(g.as_raw().as_slice()),
            _ => None,
        };
        let p = DVec2::new(f64::from(p.x), f64::from(p.y));
        let mut dirty = Rect::empty();
        let active = !locks[self.target as usize];
        let Some(a) = self.prev.replace(p) else {
            if active {
                self.dab(map, locks, guide, p, &mut dirty);
            }
            self.changed = self.changed.union(dirty);
            return Ok(dirty);
        };
        let d = p - a;
        let len = d.length();
        if !(len > 0.0 && len.is_finite()) {
            return Ok(dirty);
        }
        let dir = d / len;
        let step = self.step;
        // Dab k (k = 0..=n) lies at path distance `first + k·step` from `a`.
        let first = step - self.since_last;
        if len < first {
            self.since_last += len;
            return Ok(dirty);
        }
        let n = ((len - first) / step).floor();
        self.since_last = (len - (first + n * step)).clamp(0.0, step);
        if !active {
            return Ok(dirty);
        }
        // Only dabs that can reach the map are painted; this keeps a point far
        // outside the map from costing one dab per step of the way.
        let margin = self.radius + 1.0;
        let lo = DVec2::splat(-margin);
        let hi = DVec2::new(f64::from(self.width), f64::from(self.height)) + margin;
        let Some((t0, t1)) = clip_segment(a, dir, len, lo, hi) else {
            return Ok(dirty);
        };
        let k0 = ((t0 - first) / step).ceil().max(0.0);
        let k1 = ((t1 - first) / step).floor().min(n);
        // At huge coordinates f64 cannot resolve `step`; the box diagonal over
        // the step bounds the number of dabs that truly fit inside it.
        let cap = ((hi - lo).length() / step).ceil() + 2.0;
        let count = (k1 - k0 + 1.0).clamp(0.0, cap) as u64;
        for i in 0..count {
            let t = first + (k0 + i as f64) * step;
            self.dab(map, locks, guide, a + dir * t, &mut dirty);
        }
        self.changed = self.changed.union(dirty);
        Ok(dirty)
    }

    /// Lifts the pen: the next point starts a new run of dabs instead of
    /// joining the last one with a line (a stroke that jumps across a UV
    /// seam, or leaves the surface and comes back, joins nothing between).
    pub fn lift(&mut self) {
        self.prev = None;
        self.since_last = 0.0;
    }

    /// Ends the stroke and returns its undo record (covering the union of
    /// everything it changed). A map of another size than the stroke's gives
    /// an empty record.
    #[must_use]
    pub fn finish(self, map: &LabelMap) -> LabelEdit {
        let rect = self.changed;
        if rect.is_empty()
            || check_map(map).is_err()
            || (map.width, map.height) != (self.width, self.height)
        {
            return LabelEdit::empty();
        }
        let after = read_rect(map, rect);
        let mut before = after.clone();
        let rw = rect.width() as usize;
        for ty in rect.y0 / TILE..=(rect.y1 - 1) / TILE {
            for tx in rect.x0 / TILE..=(rect.x1 - 1) / TILE {
                let Some(Some(tile)) = self.tiles.get((ty * self.tiles_x + tx) as usize) else {
                    continue;
                };
                let part = rect.intersect(Rect::new(
                    tx * TILE,
                    ty * TILE,
                    (tx + 1) * TILE,
                    (ty + 1) * TILE,
                ));
                for y in part.y0..part.y1 {
                    let src = ((y - ty * TILE) * TILE + part.x0 - tx * TILE) as usize;
                    let dst = (y - rect.y0) as usize * rw + (part.x0 - rect.x0) as usize;
                    let n = part.width() as usize;
                    if let (Some(d), Some(s)) =
                        (before.get_mut(dst..dst + n), tile.orig.get(src..src + n))
                    {
                        d.copy_from_slice(s);
                    }
                }
            }
        }
        LabelEdit {
            rect,
            before,
            after,
        }
    }

    /// Brush strength at distance `d` from the dab centre.
    #[inline]
    fn strength(&self, d2: f64) -> f32 {
        let r = self.radius;
        if d2 > r * r {
            return 0.0;
        }
        let d = d2.sqrt();
        if d <= self.inner {
            1.0
        } else {
            // d > inner here, so the divisor is positive.
            ((r - d) / (r - self.inner)) as f32
        }
    }

    /// One dab centred at `c`.
    fn dab(
        &mut self,
        map: &mut LabelMap,
        locks: &Locks,
        guide: Option<&[u8]>,
        c: DVec2,
        dirty: &mut Rect,
    ) {
        match (self.mode, guide) {
            (BrushMode::Snap { .. }, Some(g)) => self.snap_dab(map, locks, g, c, dirty),
            (BrushMode::Snap { .. }, None) => {}
            _ => {
                let r = self.radius;
                let Some((i0, i1)) = texel_span(c.y, r, self.height) else {
                    return;
                };
                for i in i0..=i1 {
                    let dy = f64::from(i) + 0.5 - c.y;
                    let half = (r * r - dy * dy).max(0.0).sqrt();
                    let Some((j0, j1)) = texel_span(c.x, half, self.width) else {
                        continue;
                    };
                    for j in j0..=j1 {
                        let dx = f64::from(j) + 0.5 - c.x;
                        let s = self.strength(dx * dx + dy * dy);
                        if s > 0.0 {
                            self.apply(map, locks, j, i, s, dirty);
                        }
                    }
                }
            }
        }
    }

    /// A snapping dab: a 4-connected search from the centre texel, inside the
    /// dab disc, through texels of similar guide colour.
    fn snap_dab(
        &mut self,
        map: &mut LabelMap,
        locks: &Locks,
        guide: &[u8],
        c: DVec2,
        dirty: &mut Rect,
    ) {
        let (w, h) = (self.width, self.height);
        let (fx, fy) = (c.x.floor(), c.y.floor());
        if fx < 0.0 || fy < 0.0 || fx >= f64::from(w) || fy >= f64::from(h) {
            return;
        }
        let (sx, sy) = (fx as u32, fy as u32);
        let seed = sy as usize * w as usize + sx as usize;
        let Some(&[r, g, b, a]) = guide.get(4 * seed..4 * seed + 4) else {
            return;
        };
        // Locked texels neither change nor conduct, as in flood fill.
        if a == 0 || map.ids.get(seed).is_none_or(|&id| locks[id as usize]) {
            return;
        }
        let reference = [r, g, b];
        let radius = self.radius;
        let (Some((i0, i1)), Some((j0, j1))) =
            (texel_span(c.y, radius, h), texel_span(c.x, radius, w))
        else {
            // The disc holds no texel centre: nothing reaches coverage.
            return;
        };
        let area = Rect::new(j0, i0, j1 + 1, i1 + 1).union(Rect::new(sx, sy, sx + 1, sy + 1));
        let (wu, r2, tol) = (w as usize, radius * radius, self.tol);
        let ids = &map.ids;
        let spans = scan_fill(area, (sx, sy), |x, y| {
            let dx = f64::from(x) + 0.5 - c.x;
            let dy = f64::from(y) + 0.5 - c.y;
            let i = y as usize * wu + x as usize;
            dx * dx + dy * dy <= r2
                && ids.get(i).is_some_and(|&id| !locks[id as usize])
                && similar(guide, i, reference, tol)
        });
        // Painting only ever writes the unlocked target, so applying after
        // the search sees the same region as applying during it.
        for (y, x0, x1) in spans {
            let dy = f64::from(y) + 0.5 - c.y;
            for x in x0..x1 {
                let dx = f64::from(x) + 0.5 - c.x;
                let s = self.strength(dx * dx + dy * dy);
                if s > 0.0 {
                    self.apply(map, locks, x, y, s, dirty);
                }
            }
        }
    }

    /// Adds strength `s` to texel (x, y) and relabels it once covered.
    #[inline]
    fn apply(
        &mut self,
        map: &mut LabelMap,
        locks: &Locks,
        x: u32,
        y: u32,
        s: f32,
        dirty: &mut Rect,
    ) {
        let (tx, ty) = (x / TILE, y / TILE);
        let ti = (ty * self.tiles_x + tx) as usize;
        let Some(slot) = self.tiles.get_mut(ti) else {
            return;
        };
        let w = self.width as usize;
        let tile = slot.get_or_insert_with(|| {
            // Snapshot the tile's ids before the stroke's first change there.
            let mut orig = vec![0u8; (TILE * TILE) as usize];
            let x0 = tx * TILE;
            let x1 = (x0 + TILE).min(self.width);
            for row in ty * TILE..((ty + 1) * TILE).min(self.height) {
                let src = row as usize * w;
                let dst = ((row - ty * TILE) * TILE) as usize;
                let n = (x1 - x0) as usize;
                if let (Some(d), Some(s)) = (
                    orig.get_mut(dst..dst + n),
                    map.ids.get(src + x0 as usize..src + x1 as usize),
                ) {
                    d.copy_from_slice(s);
                }
            }
            Tile {
                cov: vec![0.0; (TILE * TILE) as usize],
                orig,
            }
        });
        let k = ((y - ty * TILE) * TILE + (x - tx * TILE)) as usize;
        let Some(cov) = tile.cov.get_mut(k) else {
            return;
        };
        *cov = (*cov + s).min(1.0);
        if *cov < 0.5 {
            return;
        }
        let Some(id) = map.ids.get_mut(y as usize * w + x as usize) else {
            return;
        };
        if *id != self.target && !locks[*id as usize] {
            *id = self.target;
            dirty.include(x, y);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::paint::test_support::{
        H, NO_LOCKS, W, centre, diff, params, point, reference_region, scene, stroke, two_tone,
        within,
    };
    use crate::paint::{compose_overlay, flood_fill};
    use proptest::prelude::*;

    fn hard(radius: f32) -> BrushParams {
        BrushParams {
            radius,
            hardness: 1.0,
            spacing: 0.25,
        }
    }

    fn dist_to_segment(p: DVec2, a: DVec2, b: DVec2) -> f64 {
        let ab = b - a;
        let l2 = ab.length_squared();
        let t = if l2 > 0.0 {
            ((p - a).dot(ab) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (a + ab * t - p).length()
    }

    #[test]
    fn hard_single_dab_is_the_disc_of_texel_centres() {
        for (c, r) in [
            (Vec2::new(10.0, 10.0), 4.0),
            (Vec2::new(10.3, 9.6), 3.7),
            (Vec2::new(0.2, 19.9), 6.0),
            (Vec2::new(12.5, 12.5), 0.5),
            (Vec2::new(7.7, 3.1), 0.3),
        ] {
            let mut map = LabelMap::new(24, 20);
            let e = stroke(
                &mut map,
                3,
                hard(r),
                BrushMode::Paint,
                &NO_LOCKS,
                None,
                &[c],
            );
            let mut expected = 0;
            for y in 0..20 {
                for x in 0..24 {
                    let inside = centre(x, y).distance(c.as_dvec2()) <= f64::from(r);
                    expected += usize::from(inside);
                    let id = map.ids[(y * 24 + x) as usize];
                    assert_eq!(id, if inside { 3 } else { 0 }, "({x},{y}) c={c} r={r}");
                }
            }
            assert_eq!(e.changed_texels(), expected, "c={c} r={r}");
        }
    }

    #[test]
    fn soft_single_dab_paints_half_strength_disc_and_overlaps_fill_in() {
        let params = BrushParams {
            radius: 8.0,
            hardness: 0.0,
            spacing: 0.25,
        };
        let mut one = LabelMap::new(40, 24);
        let c = Vec2::new(20.3, 12.2);
        stroke(&mut one, 1, params, BrushMode::Paint, &NO_LOCKS, None, &[c]);
        for (i, &id) in one.ids.iter().enumerate() {
            let d = centre((i % 40) as u32, (i / 40) as u32).distance(c.as_dvec2());
            // Strength (8 − d)/8 ≥ 0.5 ⇔ d ≤ 4.
            assert_eq!(id == 1, d <= 4.0, "texel {i} at d = {d}");
        }
        // Along a line, texels 5.5 from it get several weak dabs that add up.
        let mut line = LabelMap::new(40, 24);
        let pts = [Vec2::new(5.0, 12.0), Vec2::new(35.0, 12.0)];
        stroke(
            &mut line,
            1,
            params,
            BrushMode::Paint,
            &NO_LOCKS,
            None,
            &pts,
        );
        assert_eq!(line.ids[17 * 40 + 20], 1, "y = 17.5 is 5.5 from the line");
        assert_eq!(
            line.ids[(12 + 8) * 40 + 20],
            0,
            "y = 20.5 is beyond the radius"
        );
    }

    #[test]
    fn erase_writes_zero_and_locks_protect() {
        let mut map = LabelMap::new(16, 16);
        for (i, v) in map.ids.iter_mut().enumerate() {
            *v = if i % 16 < 8 { 2 } else { 5 };
        }
        let mut locks = NO_LOCKS;
        locks[5] = true;
        let e = stroke(
            &mut map,
            9,
            hard(30.0),
            BrushMode::Erase,
            &locks,
            None,
            &[Vec2::new(8.0, 8.0)],
        );
        for (i, &v) in map.ids.iter().enumerate() {
            assert_eq!(v, if i % 16 < 8 { 0 } else { 5 }, "texel {i}");
        }
        assert_eq!(e.changed_texels(), 128);
        assert_eq!(e.rect, Rect::new(0, 0, 8, 16));
        // Painting a locked material changes nothing, even over free texels.
        let before = map.clone();
        let e = stroke(
            &mut map,
            5,
            hard(30.0),
            BrushMode::Paint,
            &locks,
            None,
            &[Vec2::new(3.0, 3.0), Vec2::new(9.0, 9.0)],
        );
        assert!(e.is_empty() && e.rect.is_empty());
        assert_eq!(map, before);
    }

    #[test]
    fn snap_brush_stops_at_colour_edge_where_plain_brush_crosses() {
        let guide = two_tone(24, 24, 10, [200, 40, 40], [40, 40, 200]);
        let path = [Vec2::new(7.0, 2.0), Vec2::new(7.0, 22.0)];
        let mut plain = LabelMap::new(24, 24);
        stroke(
            &mut plain,
            4,
            hard(5.0),
            BrushMode::Paint,
            &NO_LOCKS,
            None,
            &path,
        );
        let mut snap = LabelMap::new(24, 24);
        let mode = BrushMode::Snap { tolerance: 0.1 };
        stroke(
            &mut snap,
            4,
            hard(5.0),
            mode,
            &NO_LOCKS,
            Some(&guide),
            &path,
        );
        let row = 12 * 24;
        assert_eq!(
            &plain.ids[row + 2..row + 12],
            &[4; 10],
            "plain reaches x = 11"
        );
        assert_eq!(
            &snap.ids[row + 2..row + 10],
            &[4; 8],
            "snap fills up to the edge"
        );
        for y in 0..24 {
            for x in 10..24 {
                assert_eq!(
                    snap.ids[y * 24 + x],
                    0,
                    "snap crossed the edge at ({x},{y})"
                );
            }
        }
        // Inside one colour it paints like the plain brush.
        for y in 0..24 {
            for x in 0..10 {
                assert_eq!(snap.ids[y * 24 + x], plain.ids[y * 24 + x], "({x},{y})");
            }
        }
        let mut s = Stroke::begin(&snap, 1, hard(3.0), mode).expect("begin");
        let e = s.add_point(&mut snap, &NO_LOCKS, None, Vec2::ONE);
        assert_eq!(e, Err(PaintError::NoGuide));
    }

    #[test]
    fn non_finite_and_out_of_range_inputs_are_errors() {
        let mut map = LabelMap::new(8, 8);
        let bad = |p: BrushParams| Stroke::begin(&map, 1, p, BrushMode::Paint).map(|_| ());
        assert!(matches!(bad(hard(f32::NAN)), Err(PaintError::Radius(_))));
        assert_eq!(bad(hard(0.0)), Err(PaintError::Radius(0.0)));
        assert_eq!(
            bad(hard(f32::INFINITY)),
            Err(PaintError::Radius(f32::INFINITY))
        );
        let p = BrushParams {
            hardness: 1.5,
            ..Default::default()
        };
        assert_eq!(bad(p), Err(PaintError::Hardness(1.5)));
        let p = BrushParams {
            hardness: f32::NAN,
            ..Default::default()
        };
        assert!(matches!(bad(p), Err(PaintError::Hardness(_))));
        let p = BrushParams {
            spacing: 0.0,
            ..Default::default()
        };
        assert_eq!(bad(p), Err(PaintError::Spacing(0.0)));
        let snap = BrushMode::Snap {
            tolerance: f32::NAN,
        };
        assert!(matches!(
            Stroke::begin(&map, 1, BrushParams::default(), snap),
            Err(PaintError::Tolerance(_))
        ));
        let mut s = Stroke::begin(&map, 1, BrushParams::default(), BrushMode::Paint).expect("ok");
        assert!(matches!(
            s.add_point(&mut map, &NO_LOCKS, None, Vec2::new(f32::NAN, 1.0)),
            Err(PaintError::Point { .. })
        ));
        let mut other = LabelMap::new(9, 8);
        assert!(matches!(
            s.add_point(&mut other, &NO_LOCKS, None, Vec2::ONE),
            Err(PaintError::SizeMismatch { .. })
        ));
        let guide = RgbaImage::new(8, 8);
        assert!(matches!(
            flood_fill(&mut map, &guide, (0, 0), -0.1, 1, &NO_LOCKS),
            Err(PaintError::Tolerance(_))
        ));
        let broken = LabelMap {
            width: 8,
            height: 8,
            ids: vec![0; 3],
        };
        assert_eq!(
            Stroke::begin(&broken, 1, BrushParams::default(), BrushMode::Paint).map(|_| ()),
            Err(PaintError::MapLength {
                width: 8,
                height: 8,
                len: 3
            })
        );
    }

    #[test]
    fn stroke_on_large_map_is_cheap_sanity() {
        // Sanity only (timing belongs in benches): a short stroke on a 2048²
        // map and the overlay of its dirty rect produce the expected values.
        let n = 2048;
        let mut map = LabelMap::new(n, n);
        let guide = RgbaImage::from_pixel(n, n, image::Rgba([10, 10, 10, 255]));
        let mut overlay = RgbaImage::new(n, n);
        let mut colours = [[0u8; 3]; 256];
        colours[3] = [250, 0, 0];
        let params = BrushParams::default();
        let mut s = Stroke::begin(&map, 3, params, BrushMode::Paint).expect("begin");
        let mut total = Rect::empty();
        // 20 dabs: one, then 19 steps of spacing·radius = 3 texels.
        for k in 0..20 {
            let p = Vec2::new(1000.0 + 3.0 * k as f32, 1000.0);
            let dirty = s.add_point(&mut map, &NO_LOCKS, None, p).expect("point");
            compose_overlay(
                &mut overlay,
                &guide,
                &map,
                &colours,
                &[true; 256],
                1.0,
                dirty,
            )
            .expect("compose");
            total = total.union(dirty);
        }
        let e = s.finish(&map);
        assert_eq!(e.rect, total);
        // Painted half-width r·(1+h)/2 = 10.8 around the segment (1000..1057, 1000):
        // texel centres from 989.5 to 1067.5 across, 989.5 to 1010.5 down.
        assert_eq!(e.rect, Rect::new(989, 989, 1068, 1011));
        assert_eq!(overlay.get_pixel(1030, 1000).0, [250, 0, 0, 255]);
        assert_eq!(
            overlay.get_pixel(1030, 1020).0,
            [0, 0, 0, 0],
            "outside dirty rects"
        );
        e.undo(&mut map);
        assert!(map.ids.iter().all(|&v| v == 0));
    }

    proptest! {
        #[test]
        fn stroke_changes_only_texels_within_radius_of_the_path(
            params in params(),
            mode in prop_oneof![Just(BrushMode::Paint), Just(BrushMode::Erase)],
            points in prop::collection::vec(point(15.0), 1..6),
        ) {
            let mut map = LabelMap::new(W, H);
            map.ids.fill(1);
            let before = map.clone();
            stroke(&mut map, 2, params, mode, &NO_LOCKS, None, &points);
            let pts: Vec<DVec2> = points.iter().map(|p| p.as_dvec2()).collect();
            for (x, y) in diff(&before, &map) {
                let c = centre(x, y);
                let d = if pts.len() == 1 {
                    c.distance(pts[0])
                } else {
                    pts.windows(2).map(|s| dist_to_segment(c, s[0], s[1])).fold(f64::INFINITY, f64::min)
                };
                prop_assert!(d <= f64::from(params.radius) + 1e-3, "({}, {}) at {}", x, y, d);
            }
        }

        #[test]
        fn snap_dab_matches_texel_by_texel_reference(
            (map, guide) in scene(),
            c in point(2.0),
            radius in 0.3f32..8.0,
            tolerance in (0u8..150).prop_map(|k| (f32::from(k) + 0.5) / 255.0),
            locked in prop::array::uniform5(any::<bool>()),
        ) {
            let mut locks = NO_LOCKS;
            locks[..5].copy_from_slice(&locked);
            let material = 3;
            let mut want = map.clone();
            let (sx, sy) = (c.x.floor(), c.y.floor());
            let inside = sx >= 0.0 && sy >= 0.0 && sx < W as f32 && sy < H as f32;
            let free = |x: u32, y: u32| !locks[map.ids[(y * W + x) as usize] as usize];
            let in_disc = |x: u32, y: u32| {
                let d = centre(x, y) - c.as_dvec2();
                d.x * d.x + d.y * d.y <= f64::from(radius) * f64::from(radius)
            };
            if inside && !locks[material as usize] {
                let seed = (sx as u32, sy as u32);
                let sp = guide.get_pixel(seed.0, seed.1).0;
                if sp[3] != 0 && free(seed.0, seed.1) {
                    let reference = [sp[0], sp[1], sp[2]];
                    let region = reference_region(seed, |x, y| {
                        in_disc(x, y) && free(x, y) && within(&guide, x, y, reference, tolerance)
                    });
                    for (x, y) in region {
                        if in_disc(x, y) {
                            want.ids[(y * W + x) as usize] = material;
                        }
                    }
                }
            }
            let mut got = map.clone();
            let mode = BrushMode::Snap { tolerance };
            stroke(&mut got, material, hard(radius), mode, &locks, Some(&guide), &[c]);
            prop_assert_eq!(got, want);
        }
    }
}
