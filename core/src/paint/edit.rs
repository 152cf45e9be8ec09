//! What an edit leaves behind: [`Rect`], the texel rectangles every
//! operation reports as changed, and [`LabelEdit`], the exact bytes of such
//! a rectangle before and after an edit, so that the editor's undo stack
//! restores and reapplies edits byte for byte.

use super::check_map;
use crate::labels::LabelMap;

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
    pub(super) fn include(&mut self, x: u32, y: u32) {
        *self = self.union(Rect::new(x, y, x + 1, y + 1));
    }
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
pub(super) fn write_rect(map: &mut LabelMap, rect: Rect, bytes: &[u8]) {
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
pub(super) fn read_rect(map: &LabelMap, rect: Rect) -> Vec<u8> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::paint::test_support::{NO_LOCKS, bbox, diff, op, run, scene};
    use proptest::prelude::*;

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

    proptest! {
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
    }
}
