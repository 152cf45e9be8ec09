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
//! Files: `brush` (strokes and dabs), `fill` (flood and polygon fills and
//! the region search they share with the snapping brush), `overlay` (the
//! preview) and `edit` ([`Rect`] and the [`LabelEdit`] undo records).
//!
//! This module depends on nothing but [`crate::labels`], glam, image, rayon
//! and thiserror; it knows nothing of egui.

use thiserror::Error;

use crate::labels::LabelMap;

mod brush;
mod edit;
mod fill;
mod overlay;
#[cfg(test)]
mod test_support;

pub use brush::{BrushMode, BrushParams, MIN_SPACING, Stroke};
pub use edit::{LabelEdit, Rect};
pub use fill::{fill_polygon, flood_fill};
pub use overlay::compose_overlay;

/// Per material id: true = locked (its texels are never changed by any operation).
pub type Locks = [bool; 256];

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

#[cfg(test)]
mod tests {
    use super::test_support::{H, NO_LOCKS, Op, W, bbox, diff, mode, op, point, run, scene};
    use super::*;
    use glam::Vec2;
    use image::RgbaImage;
    use proptest::prelude::*;

    proptest! {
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
