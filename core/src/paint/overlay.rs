//! The overlay preview of the segmentation editor: the guide texture with
//! each visible material's colour blended over it, recomposed only inside
//! the rectangle an edit changed so that a brush stroke redraws in time
//! proportional to the brush, not the map.

use image::RgbaImage;
use rayon::prelude::*;

use super::edit::Rect;
use super::{PaintError, check_map, check_size};
use crate::labels::LabelMap;

/// Recolours the overlay preview of a rectangle: for each texel, guide
/// colour blended with the label's colour at `opacity` (0..1) where the
/// label is non-zero and `visible[label]`; alpha = 255 where guide alpha != 0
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
}
