//! Images in linear light with premultiplied alpha, the working form of
//! every capture image: bilinear filtering of premultiplied values weights
//! each tap by its coverage, so background never bleeds into the figure.

use glam::Vec4;
use image::RgbaImage;

use crate::color;

/// Linear RGB premultiplied by alpha, plus alpha, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Premultiplied linear RGBA per pixel.
    pub data: Vec<Vec4>,
}

/// The four bilinear taps of a position: pixel indices and weights.
pub type Taps = [(usize, f32); 4];

impl LinearImage {
    /// A transparent image.
    #[must_use]
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            data: vec![Vec4::ZERO; width as usize * height as usize],
        }
    }

    /// Decodes 8-bit sRGB with straight alpha.
    #[must_use]
    pub fn from_rgba8(img: &RgbaImage) -> Self {
        let table = color::decode_table();
        let data = img
            .pixels()
            .map(|p| {
                let a = p.0[3] as f32 / 255.0;
                Vec4::new(
                    table[p.0[0] as usize] * a,
                    table[p.0[1] as usize] * a,
                    table[p.0[2] as usize] * a,
                    a,
                )
            })
            .collect();
        Self {
            width: img.width(),
            height: img.height(),
            data,
        }
    }

    /// Encodes to 8-bit sRGB with straight alpha.
    #[must_use]
    pub fn to_rgba8(&self) -> RgbaImage {
        let mut out = RgbaImage::new(self.width, self.height);
        for (o, v) in out.pixels_mut().zip(&self.data) {
            let a = v.w.clamp(0.0, 1.0);
            let c = if a > 0.0 {
                v.truncate() / v.w
            } else {
                v.truncate()
            };
            o.0 = [
                color::encode_u8(c.x),
                color::encode_u8(c.y),
                color::encode_u8(c.z),
                (a * 255.0 + 0.5) as u8,
            ];
        }
        out
    }

    /// Bilinear taps at pixel coordinates (x, y), where the centre of pixel
    /// (i, j) is (j + 0.5, i + 0.5). Taps outside the image are clamped to
    /// the border. `None` for non-finite coordinates or points more than
    /// half a pixel outside the image.
    #[inline]
    #[must_use]
    pub fn taps(&self, x: f32, y: f32) -> Option<Taps> {
        taps(self.width, self.height, x, y)
    }

    /// Bilinearly filtered premultiplied value; transparent outside.
    #[must_use]
    pub fn sample(&self, x: f32, y: f32) -> Vec4 {
        match self.taps(x, y) {
            Some(t) => t.iter().map(|&(i, w)| self.data[i] * w).sum(),
            None => Vec4::ZERO,
        }
    }
}

/// `f32::floor` without the libm call that baseline x86-64 compiles it to
/// (no SSE4.1 `roundss`); exact for |x| < 2³¹.
#[inline]
fn floor(x: f32) -> f32 {
    let t = x as i32 as f32;
    if t > x { t - 1.0 } else { t }
}

/// Bilinear taps in a `width`×`height` grid; see [`LinearImage::taps`].
#[inline]
#[must_use]
pub fn taps(width: u32, height: u32, x: f32, y: f32) -> Option<Taps> {
    let (w, h) = (width as f32, height as f32);
    if !(x >= -0.5 && y >= -0.5 && x <= w + 0.5 && y <= h + 0.5) {
        return None;
    }
    let fx = x - 0.5;
    let fy = y - 0.5;
    let x0 = floor(fx);
    let y0 = floor(fy);
    let tx = fx - x0;
    let ty = fy - y0;
    let xmax = width as i64 - 1;
    let ymax = height as i64 - 1;
    let cx0 = (x0 as i64).clamp(0, xmax) as usize;
    let cx1 = (x0 as i64 + 1).clamp(0, xmax) as usize;
    let cy0 = (y0 as i64).clamp(0, ymax) as usize;
    let cy1 = (y0 as i64 + 1).clamp(0, ymax) as usize;
    let row = width as usize;
    Some([
        (cy0 * row + cx0, (1.0 - tx) * (1.0 - ty)),
        (cy0 * row + cx1, tx * (1.0 - ty)),
        (cy1 * row + cx0, (1.0 - tx) * ty),
        (cy1 * row + cx1, tx * ty),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgba;

    #[test]
    fn premultiplied_round_trip() {
        let mut img = RgbaImage::new(3, 1);
        img.put_pixel(0, 0, Rgba([200, 100, 50, 255]));
        img.put_pixel(1, 0, Rgba([10, 20, 30, 128]));
        img.put_pixel(2, 0, Rgba([0, 0, 0, 0]));
        let lin = LinearImage::from_rgba8(&img);
        let back = lin.to_rgba8();
        for (a, b) in img.pixels().zip(back.pixels()) {
            for k in 0..4 {
                assert!((a.0[k] as i32 - b.0[k] as i32).abs() <= 1, "{a:?} {b:?}");
            }
        }
    }

    #[test]
    fn bilinear_weights_sum_to_one_and_hit_centres() {
        let mut img = LinearImage::new(4, 4);
        for (i, v) in img.data.iter_mut().enumerate() {
            *v = Vec4::splat(i as f32);
        }
        assert_eq!(img.sample(1.5, 2.5), Vec4::splat(9.0));
        assert!((img.sample(2.0, 2.5).x - 9.5).abs() < 1e-6);
        let t = img.taps(0.1, 3.9).expect("inside");
        assert!((t.iter().map(|t| t.1).sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(img.taps(f32::NAN, 1.0).is_none());
        assert!(img.taps(-3.0, 1.0).is_none());
    }

    #[test]
    fn fast_floor_matches_std() {
        for x in [
            -1.0f32, -0.75, -0.5, -0.0, 0.0, 0.3, 1.0, 1.5, 511.999, 1e6, -3.2,
        ] {
            assert_eq!(floor(x), x.floor(), "{x}");
        }
    }

    #[test]
    fn background_does_not_bleed() {
        // Half-covered neighbourhood: un-premultiplied colour stays the figure's.
        let mut img = RgbaImage::new(2, 1);
        img.put_pixel(0, 0, Rgba([255, 0, 0, 255]));
        img.put_pixel(1, 0, Rgba([0, 255, 0, 0]));
        let s = LinearImage::from_rgba8(&img).sample(1.0, 0.5);
        assert!((s.w - 0.5).abs() < 1e-6);
        assert!((s.x / s.w - 1.0).abs() < 1e-6 && s.y == 0.0);
    }
}
