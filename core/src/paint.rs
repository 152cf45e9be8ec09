//! Editing label maps: brush strokes, flood fill, lasso (polygon) fill and
//! the overlay preview of the material-segmentation editor.
//!
//! Every operation works on a [`LabelMap`] (material id per texel, 0 = none)
//! in UV space, optionally guided by the RGBA8 top texture layer (alpha 0 =
//! no data there). Coordinates are continuous texel coordinates: texel
//! (row i, column j) covers `[j, j+1) × [i, i+1)` and has its centre at
//! `(j + 0.5, i + 0.5)`; x grows to the right, y downwards (row 0 is the top
//! row, as in [`LabelMap`]).
//!
//! Every edit returns (or, for a stroke, ends with) a [`LabelEdit`]: the
//! exact bytes of the changed rectangle before and after, so the editor's
//! undo stack restores and reapplies edits byte for byte.
//!
//! Locks ([`Locks`]) protect materials: a texel whose current id is locked
//! is never changed by any operation (erasing included), locked texels stop
//! fills and the snapping brush, and an operation whose own id is locked
//! changes nothing at all.
//!
//! Colour tolerance, wherever it is used, is the largest absolute difference
//! over R, G and B in `[0, 1]` units (`|a − b| / 255`), compared with `≤`.
//!
//! This module depends on nothing but [`crate::labels`], glam and image; it
//! knows nothing of egui.

use glam::{DVec2, Vec2};
use image::RgbaImage;
use rayon::prelude::*;
use thiserror::Error;

use crate::labels::LabelMap;

/// Per material id: true = locked (its texels are never changed by any operation).
pub type Locks = [bool; 256];

/// Smallest accepted [`BrushParams::spacing`]: denser dabs change nothing
/// visible on a discrete label map but multiply the work.
pub const MIN_SPACING: f32 = 0.05;

/// Dabs are never placed closer than this many texels apart, whatever the
/// radius, so that a tiny brush dragged across the map stays cheap.
const MIN_STEP: f64 = 0.125;

/// Side of the square tiles in which a stroke keeps its coverage and the
/// texels' original ids; only tiles the brush touches are allocated.
const TILE: u32 = 64;

/// Why an edit could not be made.
#[derive(Debug, Error, PartialEq)]
pub enum PaintError {
    /// Brush radius not finite or not above 0.
    #[error("brush radius must be a finite number above 0, got {0}")]
    Radius(f32),
    /// Brush hardness not within 0..=1.
    #[error("brush hardness must be within 0..=1, got {0}")]
    Hardness(f32),
    /// Dab spacing not finite or below [`MIN_SPACING`].
    #[error("brush spacing must be a finite number of at least {MIN_SPACING}, got {0}")]
    Spacing(f32),
    /// Colour tolerance not within 0..=1.
    #[error("colour tolerance must be within 0..=1, got {0}")]
    Tolerance(f32),
    /// Overlay opacity not within 0..=1.
    #[error("overlay opacity must be within 0..=1, got {0}")]
    Opacity(f32),
    /// An image (guide, destination) or map differs in size from the label map.
    #[error("{what} is {got_width}x{got_height} but the label map is {width}x{height}")]
    SizeMismatch {
        /// Which input.
        what: &'static str,
        /// Label map width.
        width: u32,
        /// Label map height.
        height: u32,
        /// Width found.
        got_width: u32,
        /// Height found.
        got_height: u32,
    },
    /// The label map's `ids` do not hold `width × height` bytes.
    #[error("label map is {width}x{height} but holds {len} ids")]
    MapLength {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Number of ids held.
        len: usize,
    },
    /// A flood-fill seed outside the map.
    #[error("seed texel ({x}, {y}) is outside the {width}x{height} map")]
    SeedOutOfBounds {
        /// Column.
        x: u32,
        /// Row.
        y: u32,
        /// Map width.
        width: u32,
        /// Map height.
        height: u32,
    },
    /// A stroke point with a NaN or infinite coordinate.
    #[error("stroke point ({x}, {y}) is not finite")]
    Point {
        /// x.
        x: f32,
        /// y.
        y: f32,
    },
    /// A polygon with fewer than 3 points.
    #[error("a polygon needs at least 3 points, got {0}")]
    TooFewPoints(usize),
    /// A polygon point with a NaN or infinite coordinate.
    #[error("polygon point {index} ({x}, {y}) is not finite")]
    PolygonPoint {
        /// Index in the polygon.
        index: usize,
        /// x.
        x: f32,
        /// y.
        y: f32,
    },
    /// The snapping brush was used without a guide image.
    #[error("the edge-snapping brush needs a guide image")]
    NoGuide,
}

/// A half-open texel rectangle `[x0, x1) × [y0, y1)`; empty when
/// `x0 >= x1 || y0 >= y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Rect {
    /// First column.
    pub x0: u32,
    /// First row.
    pub y0: u32,
    /// One past the last column.
    pub x1: u32,
    /// One past the last row.
    pub y1: u32,
}

impl Rect {
    /// The rectangle `[x0, x1) × [y0, y1)`.
    #[must_use]
    pub fn new(x0: u32, y0: u32, x1: u32, y1: u32) -> Rect {
        Rect { x0, y0, x1, y1 }
    }

    /// The empty rectangle.
    #[must_use]
    pub fn empty() -> Rect {
        Rect::default()
    }

    /// The whole of a `width × height` map.
    #[must_use]
    pub fn full(width: u32, height: u32) -> Rect {
        Rect::new(0, 0, width, height)
    }

    /// True when it holds no texel.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.x0 >= self.x1 || self.y0 >= self.y1
    }

    /// The smallest rectangle holding both (an empty one adds nothing).
    #[must_use]
    pub fn union(self, o: Rect) -> Rect {
        match (self.is_empty(), o.is_empty()) {
            (true, true) => Rect::empty(),
            (true, false) => o,
            (false, true) => self,
            (false, false) => Rect {
                x0: self.x0.min(o.x0),
                y0: self.y0.min(o.y0),
                x1: self.x1.max(o.x1),
                y1: self.y1.max(o.y1),
            },
        }
    }

    /// The texels in both ([`Rect::empty`] when none).
    #[must_use]
    pub fn intersect(self, o: Rect) -> Rect {
        let r = Rect {
            x0: self.x0.max(o.x0),
            y0: self.y0.max(o.y0),
            x1: self.x1.min(o.x1),
            y1: self.y1.min(o.y1),
        };
        if r.is_empty() { Rect::empty() } else { r }
    }

    /// Width in texels (0 when empty).
    #[must_use]
    pub fn width(&self) -> u32 {
        if self.is_empty() {
            0
        } else {
            self.x1 - self.x0
        }
    }

    /// Height in texels (0 when empty).
    #[must_use]
    pub fn height(&self) -> u32 {
        if self.is_empty() {
            0
        } else {
            self.y1 - self.y0
        }
    }

    /// Number of texels.
    #[must_use]
    pub fn area(&self) -> usize {
        self.width() as usize * self.height() as usize
    }

    /// True when texel (column x, row y) is inside.
    #[must_use]
    pub fn contains(&self, x: u32, y: u32) -> bool {
        x >= self.x0 && x < self.x1 && y >= self.y0 && y < self.y1
    }

    /// Grows to hold texel (x, y); `x`, `y` must be below `u32::MAX`,
    /// which every texel index of a map is.
    fn include(&mut self, x: u32, y: u32) {
        *self = self.union(Rect::new(x, y, x + 1, y + 1));
    }
}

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

/// One undoable edit: the exact bytes of a rectangle before and after.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelEdit {
    /// The rectangle (tight around the changed texels).
    pub rect: Rect,
    /// Ids of `rect` before the edit, row-major.
    pub before: Vec<u8>,
    /// Ids of `rect` after the edit, row-major.
    pub after: Vec<u8>,
}

impl LabelEdit {
    /// An edit that changes nothing.
    #[must_use]
    pub fn empty() -> LabelEdit {
        LabelEdit {
            rect: Rect::empty(),
            before: Vec::new(),
            after: Vec::new(),
        }
    }

    /// True when no texel changed.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.before == self.after
    }

    /// Restores the bytes before the edit. An edit that does not fit the map
    /// (recorded on a map of another size) does nothing.
    pub fn undo(&self, map: &mut LabelMap) {
        write_rect(map, self.rect, &self.before);
    }

    /// Reapplies the edit. An edit that does not fit the map does nothing.
    pub fn redo(&self, map: &mut LabelMap) {
        write_rect(map, self.rect, &self.after);
    }

    /// Number of texels whose id the edit changes.
    #[must_use]
    pub fn changed_texels(&self) -> usize {
        self.before
            .iter()
            .zip(&self.after)
            .filter(|(a, b)| a != b)
            .count()
    }
}

/// Copies `bytes` (row-major, `rect`-sized) into `map`, or nothing when they
/// do not fit: a partial write would leave a state no undo step describes.
fn write_rect(map: &mut LabelMap, rect: Rect, bytes: &[u8]) {
    if rect.is_empty()
        || check_map(map).is_err()
        || rect.x1 > map.width
        || rect.y1 > map.height
        || bytes.len() != rect.area()
    {
        return;
    }
    let (w, rw) = (map.width as usize, rect.width() as usize);
    for (k, y) in (rect.y0..rect.y1).enumerate() {
        let start = y as usize * w + rect.x0 as usize;
        if let (Some(dst), Some(src)) = (
            map.ids.get_mut(start..start + rw),
            bytes.get(k * rw..(k + 1) * rw),
        ) {
            dst.copy_from_slice(src);
        }
    }
}

/// The ids of `rect` (inside the map), row-major.
fn read_rect(map: &LabelMap, rect: Rect) -> Vec<u8> {
    let (w, rw) = (map.width as usize, rect.width() as usize);
    let mut out = Vec::with_capacity(rect.area());
    for y in rect.y0..rect.y1 {
        let start = y as usize * w + rect.x0 as usize;
        if let Some(row) = map.ids.get(start..start + rw) {
            out.extend_from_slice(row);
        }
    }
    out
}

fn check_map(map: &LabelMap) -> Result<(), PaintError> {
    let n = map.width as usize * map.height as usize;
    if map.ids.len() != n {
        return Err(PaintError::MapLength {
            width: map.width,
            height: map.height,
            len: map.ids.len(),
        });
    }
    Ok(())
}

fn check_size(what: &'static str, map: &LabelMap, w: u32, h: u32) -> Result<(), PaintError> {
    if (w, h) != (map.width, map.height) {
        return Err(PaintError::SizeMismatch {
            what,
            width: map.width,
            height: map.height,
            got_width: w,
            got_height: h,
        });
    }
    Ok(())
}

fn check_tolerance(t: f32) -> Result<(), PaintError> {
    if (0.0..=1.0).contains(&t) {
        Ok(())
    } else {
        Err(PaintError::Tolerance(t))
    }
}

/// The largest 8-bit channel difference `d` within colour tolerance `t`
/// (0..=1), i.e. `d / 255 ≤ t`. The small allowance keeps a tolerance of
/// exactly k/255, which f32 cannot hold exactly, inclusive of k.
fn tolerance_steps(t: f32) -> u8 {
    (t * 255.0 + 1e-3).floor().clamp(0.0, 255.0) as u8
}

/// True when guide texel `i` has data and each of its colour channels is
/// within `tol` (8-bit steps) of `reference`.
#[inline]
fn similar(guide: &[u8], i: usize, reference: [u8; 3], tol: u8) -> bool {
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
fn scan_fill(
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

/// Recolours the overlay preview of a rectangle: for each texel, guide
/// colour blended with the label's colour at `opacity` (0..1) where the
/// label is non-zero and visible[label]; alpha = 255 where guide alpha != 0
/// or label != 0, else 0. `colours[id]` is the material colour. Writes into
/// `dst` (same size as the map), only inside `rect` (clipped to the map).
pub fn compose_overlay(
    dst: &mut RgbaImage,
    guide: &RgbaImage,
    map: &LabelMap,
    colours: &[[u8; 3]; 256],
    visible: &[bool; 256],
    opacity: f32,
    rect: Rect,
) -> Result<(), PaintError> {
    if !(0.0..=1.0).contains(&opacity) {
        return Err(PaintError::Opacity(opacity));
    }
    check_map(map)?;
    check_size("guide image", map, guide.width(), guide.height())?;
    check_size("overlay image", map, dst.width(), dst.height())?;
    let rect = rect.intersect(Rect::full(map.width, map.height));
    if rect.is_empty() {
        return Ok(());
    }
    // Integer blend: exact at opacity 0 and 1, and cheap per texel.
    let a = u32::from((opacity * 255.0).round() as u8);
    let w = map.width as usize;
    let (x0, x1, y0) = (rect.x0 as usize, rect.x1 as usize, rect.y0 as usize);
    let g = guide.as_raw();
    let out: &mut [u8] = dst;
    let Some(band) = out.get_mut(4 * w * y0..4 * w * rect.y1 as usize) else {
        return Ok(());
    };
    let row = |(k, orow): (usize, &mut [u8])| {
        let y = y0 + k;
        let (Some(ids), Some(gr), Some(or)) = (
            map.ids.get(y * w + x0..y * w + x1),
            g.get(4 * (y * w + x0)..4 * (y * w + x1)),
            orow.get_mut(4 * x0..4 * x1),
        ) else {
            return;
        };
        for ((&l, gp), op) in ids
            .iter()
            .zip(gr.chunks_exact(4))
            .zip(or.chunks_exact_mut(4))
        {
            if l != 0 && visible[l as usize] {
                let c = colours[l as usize];
                for k in 0..3 {
                    let v = (u32::from(gp[k]) * (255 - a) + u32::from(c[k]) * a + 127) / 255;
                    op[k] = v as u8;
                }
            } else {
                op[..3].copy_from_slice(&gp[..3]);
            }
            op[3] = if gp[3] != 0 || l != 0 { 255 } else { 0 };
        }
    };
    // Threads pay off only for big rectangles (a whole-map redraw); a
    // brush's dirty rectangle is quicker on the calling thread.
    if rect.area() >= 1 << 16 {
        band.par_chunks_mut(4 * w).enumerate().for_each(row);
    } else {
        band.chunks_mut(4 * w).enumerate().for_each(row);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const NO_LOCKS: Locks = [false; 256];

    fn hard(radius: f32) -> BrushParams {
        BrushParams {
            radius,
            hardness: 1.0,
            spacing: 0.25,
        }
    }

    /// Runs a whole stroke through `points`.
    fn stroke(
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
    fn diff(a: &LabelMap, b: &LabelMap) -> Vec<(u32, u32)> {
        (0..a.ids.len())
            .filter(|&i| a.ids[i] != b.ids[i])
            .map(|i| ((i % a.width as usize) as u32, (i / a.width as usize) as u32))
            .collect()
    }

    fn bbox(texels: &[(u32, u32)]) -> Rect {
        let mut r = Rect::empty();
        for &(x, y) in texels {
            r.include(x, y);
        }
        r
    }

    /// Guide with colour `left` for columns < `edge`, `right` from there on.
    fn two_tone(w: u32, h: u32, edge: u32, left: [u8; 3], right: [u8; 3]) -> RgbaImage {
        RgbaImage::from_fn(w, h, |x, _| {
            let c = if x < edge { left } else { right };
            image::Rgba([c[0], c[1], c[2], 255])
        })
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

    fn centre(x: u32, y: u32) -> DVec2 {
        DVec2::new(f64::from(x) + 0.5, f64::from(y) + 0.5)
    }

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
    fn rect_basics() {
        let a = Rect::new(1, 2, 4, 6);
        assert_eq!((a.width(), a.height(), a.area()), (3, 4, 12));
        assert!(a.contains(1, 2) && a.contains(3, 5));
        assert!(!a.contains(4, 2) && !a.contains(1, 6) && !a.contains(0, 3));
        assert!(Rect::empty().is_empty() && Rect::new(5, 0, 5, 9).is_empty());
        assert_eq!(Rect::new(7, 7, 3, 9).width(), 0);
        assert_eq!(a.union(Rect::empty()), a);
        assert_eq!(Rect::new(9, 9, 2, 2).union(a), a);
        assert_eq!(a.union(Rect::new(0, 5, 2, 9)), Rect::new(0, 2, 4, 9));
        assert_eq!(a.intersect(Rect::new(3, 0, 10, 3)), Rect::new(3, 2, 4, 3));
        assert_eq!(a.intersect(Rect::new(4, 0, 10, 3)), Rect::empty());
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

    #[test]
    fn compose_overlay_blends_visible_labels_inside_rect_only() {
        let mut map = LabelMap::new(4, 1);
        map.ids = vec![1, 0, 2, 1];
        let mut guide = RgbaImage::new(4, 1);
        guide.put_pixel(0, 0, image::Rgba([100, 100, 100, 255]));
        guide.put_pixel(1, 0, image::Rgba([10, 20, 30, 0]));
        guide.put_pixel(2, 0, image::Rgba([10, 20, 30, 0]));
        let mut colours = [[0u8; 3]; 256];
        colours[1] = [200, 0, 0];
        colours[2] = [0, 255, 0];
        let mut visible = [true; 256];
        visible[2] = false;
        let mut dst = RgbaImage::from_pixel(4, 1, image::Rgba([9, 9, 9, 9]));
        compose_overlay(
            &mut dst,
            &guide,
            &map,
            &colours,
            &visible,
            0.5,
            Rect::new(0, 0, 3, 1),
        )
        .expect("compose");
        assert_eq!(dst.get_pixel(0, 0).0, [150, 50, 50, 255]);
        assert_eq!(dst.get_pixel(1, 0).0, [10, 20, 30, 0]);
        assert_eq!(
            dst.get_pixel(2, 0).0,
            [10, 20, 30, 255],
            "hidden label: guide, opaque"
        );
        assert_eq!(
            dst.get_pixel(3, 0).0,
            [9, 9, 9, 9],
            "outside rect untouched"
        );
        compose_overlay(
            &mut dst,
            &guide,
            &map,
            &colours,
            &visible,
            1.0,
            Rect::new(0, 0, 99, 99),
        )
        .expect("compose");
        assert_eq!(dst.get_pixel(0, 0).0, [200, 0, 0, 255]);
        assert_eq!(dst.get_pixel(3, 0).0, [200, 0, 0, 255]);
        assert!(matches!(
            compose_overlay(&mut dst, &guide, &map, &colours, &visible, f32::NAN, Rect::empty()),
            Err(PaintError::Opacity(o)) if o.is_nan()
        ));
        assert_eq!(
            compose_overlay(
                &mut dst,
                &guide,
                &map,
                &colours,
                &visible,
                1.5,
                Rect::empty()
            ),
            Err(PaintError::Opacity(1.5))
        );
        let mut small = RgbaImage::new(2, 1);
        assert!(matches!(
            compose_overlay(
                &mut small,
                &guide,
                &map,
                &colours,
                &visible,
                0.5,
                Rect::empty()
            ),
            Err(PaintError::SizeMismatch {
                what: "overlay image",
                ..
            })
        ));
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

    // ---- property tests ----

    #[derive(Debug, Clone)]
    enum Op {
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

    const W: u32 = 20;
    const H: u32 = 16;

    fn point(range: f32) -> impl Strategy<Value = Vec2> {
        (-range..range + W as f32, -range..range + H as f32).prop_map(|(x, y)| Vec2::new(x, y))
    }

    fn params() -> impl Strategy<Value = BrushParams> {
        (0.2f32..10.0, 0.0f32..=1.0, MIN_SPACING..2.0).prop_map(|(radius, hardness, spacing)| {
            BrushParams {
                radius,
                hardness,
                spacing,
            }
        })
    }

    fn mode() -> impl Strategy<Value = BrushMode> {
        prop_oneof![
            Just(BrushMode::Paint),
            Just(BrushMode::Erase),
            (0.0f32..=1.0).prop_map(|tolerance| BrushMode::Snap { tolerance }),
        ]
    }

    fn op() -> impl Strategy<Value = Op> {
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
    fn scene() -> impl Strategy<Value = (LabelMap, RgbaImage)> {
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

    fn run(op: &Op, map: &mut LabelMap, guide: &RgbaImage, locks: &Locks) -> LabelEdit {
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
    fn reference_region(seed: (u32, u32), mut ok: impl FnMut(u32, u32) -> bool) -> Vec<(u32, u32)> {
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

    fn within(guide: &RgbaImage, x: u32, y: u32, reference: [u8; 3], tolerance: f32) -> bool {
        let p = guide.get_pixel(x, y).0;
        p[3] != 0 && (0..3).all(|k| f32::from(p[k].abs_diff(reference[k])) / 255.0 <= tolerance)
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
        fn locked_materials_never_change((map, guide) in scene(), op in op(), locked in prop::array::uniform5(any::<bool>())) {
            let mut locks = NO_LOCKS;
            locks[..5].copy_from_slice(&locked);
            let mut after = map.clone();
            let edit = run(&op, &mut after, &guide, &locks);
            for i in 0..map.ids.len() {
                if locks[map.ids[i] as usize] {
                    prop_assert_eq!(after.ids[i], map.ids[i], "locked texel {} changed", i);
                }
            }
            let target = match &op {
                Op::Stroke { mode: BrushMode::Erase, .. } => 0,
                Op::Stroke { material, .. } | Op::Flood { material, .. } | Op::Polygon { material, .. } => *material,
            };
            if locks[target as usize] {
                prop_assert_eq!(&after, &map);
                prop_assert!(edit.is_empty());
            }
        }

        #[test]
        fn undo_restores_and_redo_reapplies_exactly((map, guide) in scene(), op in op(), locked in prop::array::uniform5(any::<bool>())) {
            let mut locks = NO_LOCKS;
            locks[..5].copy_from_slice(&locked);
            let mut work = map.clone();
            let edit = run(&op, &mut work, &guide, &locks);
            let done = work.clone();
            let changed = diff(&map, &done);
            prop_assert_eq!(edit.changed_texels(), changed.len());
            prop_assert_eq!(edit.rect, bbox(&changed), "rect is tight");
            prop_assert_eq!(edit.is_empty(), changed.is_empty());
            edit.undo(&mut work);
            prop_assert_eq!(&work, &map);
            edit.redo(&mut work);
            prop_assert_eq!(&work, &done);
        }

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

        #[test]
        fn no_panic_for_any_finite_input(
            (map, guide) in scene(),
            radius in 1e-4f32..=200.0,
            hardness in 0.0f32..=1.0,
            mode in mode(),
            points in prop::collection::vec(
                prop_oneof![point(300.0), (-3e38f32..3e38, -3e38f32..3e38).prop_map(|(x, y)| Vec2::new(x, y))],
                1..6,
            ),
            rect in (any::<u32>(), any::<u32>(), any::<u32>(), any::<u32>()),
        ) {
            let mut work = map.clone();
            let params = BrushParams { radius, hardness, ..Default::default() };
            let mut s = Stroke::begin(&work, 3, params, mode).expect("begin");
            let mut union = Rect::empty();
            for &p in &points {
                let r = s.add_point(&mut work, &NO_LOCKS, Some(&guide), p).expect("point");
                prop_assert!(r.is_empty() || (r.x1 <= W && r.y1 <= H));
                union = union.union(r);
            }
            let edit = s.finish(&work);
            prop_assert_eq!(edit.rect, union);
            prop_assert_eq!(edit.rect, bbox(&diff(&map, &work)));
            let filled = fill_polygon(&mut work, &points, 2, &NO_LOCKS);
            prop_assert_eq!(filled.is_ok(), points.len() >= 3);
            let mut dst = RgbaImage::new(W, H);
            let r = Rect::new(rect.0, rect.1, rect.2, rect.3);
            compose_overlay(&mut dst, &guide, &work, &[[7; 3]; 256], &[true; 256], hardness, r).expect("compose");
        }
    }
}
