//! Image quality measures.
//!
//! PSNR compares what a viewer sees: both images composited over black and
//! encoded to 8-bit sRGB, each channel in [0, 1] (peak 1). It is measured
//! over the foreground only, as in the method's comparisons of the figure:
//! the pixels where the reference's alpha or the render's coverage is at
//! least [`MaskParams::threshold`]. A figure pixel the render misses, or a
//! background pixel it covers, therefore counts as an error.

use thiserror::Error;

use crate::color;
use crate::texture::LinearImage;

/// Why two images could not be compared.
#[derive(Debug, Error, PartialEq)]
pub enum MetricError {
    /// The images differ in size.
    #[error("image sizes differ: {0}x{1} vs {2}x{3}")]
    SizeMismatch(u32, u32, u32, u32),
}

/// Which pixels are compared.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MaskParams {
    /// Alpha at or above which a pixel is foreground.
    pub threshold: f32,
}

impl Default for MaskParams {
    fn default() -> Self {
        Self { threshold: 0.5 }
    }
}

/// Sum of squared errors and the number of channel values compared.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ErrorSum {
    /// Σ (a − b)² over compared channel values in [0, 1].
    pub sse: f64,
    /// Number of channel values compared (3 per pixel).
    pub count: u64,
}

impl ErrorSum {
    /// Adds another sum (pooling views or frames).
    pub fn add(&mut self, o: ErrorSum) {
        self.sse += o.sse;
        self.count += o.count;
    }

    /// Mean squared error, `None` when nothing was compared.
    #[must_use]
    pub fn mse(&self) -> Option<f64> {
        (self.count > 0).then(|| self.sse / self.count as f64)
    }

    /// PSNR in dB for peak 1; `None` when nothing was compared. Identical
    /// images are capped at 100 dB so reports stay finite.
    #[must_use]
    pub fn psnr(&self) -> Option<f64> {
        self.mse()
            .map(|m| if m <= 1e-10 { 100.0 } else { -10.0 * m.log10() })
    }
}

/// Squared error between a reference and a render over the foreground mask.
pub fn masked_error(
    reference: &LinearImage,
    render: &LinearImage,
    mask: &MaskParams,
) -> Result<ErrorSum, MetricError> {
    if reference.width != render.width || reference.height != render.height {
        return Err(MetricError::SizeMismatch(
            reference.width,
            reference.height,
            render.width,
            render.height,
        ));
    }
    let mut e = ErrorSum::default();
    for (a, b) in reference.data.iter().zip(&render.data) {
        if a.w < mask.threshold && b.w < mask.threshold {
            continue;
        }
        // Premultiplied linear is the colour over black.
        for k in 0..3 {
            let x = f64::from(color::encode_u8(a[k])) / 255.0;
            let y = f64::from(color::encode_u8(b[k])) / 255.0;
            e.sse += (x - y) * (x - y);
        }
        e.count += 3;
    }
    Ok(e)
}

/// Where the error of a render lies: [`masked_error`] split into the
/// silhouette band and the interior, and per pixel class (a material).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ErrorBreakdown {
    /// Every compared pixel (equals [`masked_error`]).
    pub all: ErrorSum,
    /// Compared pixels within the band radius of a silhouette of the
    /// reference or of the render.
    pub band: ErrorSum,
    /// Compared pixels outside the band.
    pub interior: ErrorSum,
    /// Per class id (index = id; 0 = no class, e.g. not covered by the render).
    pub per_class: Vec<ErrorSum>,
}

impl ErrorBreakdown {
    /// Adds another breakdown (pooling views or frames).
    pub fn add(&mut self, o: &ErrorBreakdown) {
        self.all.add(o.all);
        self.band.add(o.band);
        self.interior.add(o.interior);
        if self.per_class.len() < o.per_class.len() {
            self.per_class
                .resize(o.per_class.len(), ErrorSum::default());
        }
        for (a, b) in self.per_class.iter_mut().zip(&o.per_class) {
            a.add(*b);
        }
    }
}

/// [`masked_error`] broken down: the band is the pixels within
/// `band_radius` (Chebyshev distance) of a boundary pixel of the
/// reference's figure (alpha at or above the threshold) or of the render's
/// coverage; `classes`, one id per pixel, splits the error by class.
pub fn error_breakdown(
    reference: &LinearImage,
    render: &LinearImage,
    mask: &MaskParams,
    band_radius: usize,
    classes: Option<&[u8]>,
) -> Result<ErrorBreakdown, MetricError> {
    if reference.width != render.width || reference.height != render.height {
        return Err(MetricError::SizeMismatch(
            reference.width,
            reference.height,
            render.width,
            render.height,
        ));
    }
    let (w, h) = (reference.width as usize, reference.height as usize);
    let inside = |img: &LinearImage| -> Vec<u8> {
        img.data
            .iter()
            .map(|p| u8::from(p.w >= mask.threshold))
            .collect()
    };
    let (fa, fb) = (inside(reference), inside(render));
    let edges: Vec<bool> = boundary(&fa, w, h)
        .into_iter()
        .zip(boundary(&fb, w, h))
        .map(|(a, b)| a || b)
        .collect();
    let band = dilate(&edges, w, h, band_radius);
    let mut out = ErrorBreakdown::default();
    for (i, (a, b)) in reference.data.iter().zip(&render.data).enumerate() {
        if fa[i] == 0 && fb[i] == 0 {
            continue;
        }
        let mut e = ErrorSum::default();
        for k in 0..3 {
            let x = f64::from(color::encode_u8(a[k])) / 255.0;
            let y = f64::from(color::encode_u8(b[k])) / 255.0;
            e.sse += (x - y) * (x - y);
        }
        e.count = 3;
        out.all.add(e);
        if band[i] {
            out.band.add(e);
        } else {
            out.interior.add(e);
        }
        if let Some(c) = classes.and_then(|c| c.get(i)) {
            let c = *c as usize;
            if out.per_class.len() <= c {
                out.per_class.resize(c + 1, ErrorSum::default());
            }
            out.per_class[c].add(e);
        }
    }
    Ok(out)
}

/// How anti-aliased an image's silhouette is: of the pixels on either side
/// of its alpha = 0.5 boundary, the share with a fractional alpha (neither
/// 0 nor 1 in 8 bits). About 0 for a 1-sample-per-pixel render, most of
/// them for a camera's photograph or a path tracer's pixel filter; `None`
/// without a boundary.
#[must_use]
pub fn silhouette_softness(img: &LinearImage) -> Option<f64> {
    let (w, h) = (img.width as usize, img.height as usize);
    let fg: Vec<u8> = img.data.iter().map(|p| u8::from(p.w >= 0.5)).collect();
    let edge = boundary(&fg, w, h);
    let (mut n, mut soft) = (0usize, 0usize);
    for (e, p) in edge.iter().zip(&img.data) {
        if *e {
            n += 1;
            if p.w > 0.5 / 255.0 && p.w < 254.5 / 255.0 {
                soft += 1;
            }
        }
    }
    (n > 0).then(|| soft as f64 / n as f64)
}

/// PSNR over the foreground mask; `None` when the mask is empty.
pub fn psnr(
    reference: &LinearImage,
    render: &LinearImage,
    mask: &MaskParams,
) -> Result<Option<f64>, MetricError> {
    Ok(masked_error(reference, render, mask)?.psnr())
}

/// Segmentation scores of a label map against ground truth.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LabelScores {
    /// Mean over materials (ids ≥ 1 present in the truth) of the IoU.
    pub miou: f64,
    /// Boundary F-measure: boundary texels of each map within `tolerance`
    /// texels (Chebyshev distance) of a boundary texel of the other.
    pub boundary_f: f64,
    /// IoU per material id.
    pub per_material: Vec<(u8, f64)>,
}

/// Texels with a 4-neighbour of another label.
fn boundary(ids: &[u8], w: usize, h: usize) -> Vec<bool> {
    let mut b = vec![false; ids.len()];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let v = ids[i];
            b[i] = (x + 1 < w && ids[i + 1] != v)
                || (x > 0 && ids[i - 1] != v)
                || (y + 1 < h && ids[i + w] != v)
                || (y > 0 && ids[i - w] != v);
        }
    }
    b
}

/// Dilates a mask by `r` texels (a (2r+1)² square), separably.
fn dilate(m: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    let mut tmp = vec![false; m.len()];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r).min(w - 1));
            tmp[y * w + x] = m[y * w + a..=y * w + b].iter().any(|&v| v);
        }
    }
    let mut out = vec![false; m.len()];
    for y in 0..h {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        for x in 0..w {
            out[y * w + x] = (a..=b).any(|yy| tmp[yy * w + x]);
        }
    }
    out
}

/// Scores `pred` against `truth` (same size): IoU per material and the
/// boundary F-measure at `tolerance` texels.
pub fn label_scores(
    pred: &crate::labels::LabelMap,
    truth: &crate::labels::LabelMap,
    tolerance: usize,
) -> Result<LabelScores, MetricError> {
    if pred.width != truth.width || pred.height != truth.height || pred.ids.len() != truth.ids.len()
    {
        return Err(MetricError::SizeMismatch(
            pred.width,
            pred.height,
            truth.width,
            truth.height,
        ));
    }
    let mut inter = [0u64; 256];
    let mut union = [0u64; 256];
    let mut present = [false; 256];
    for (&p, &t) in pred.ids.iter().zip(&truth.ids) {
        present[t as usize] = true;
        if p == t {
            inter[p as usize] += 1;
            union[p as usize] += 1;
        } else {
            union[p as usize] += 1;
            union[t as usize] += 1;
        }
    }
    let per_material: Vec<(u8, f64)> = (1..=255u8)
        .filter(|&id| present[id as usize])
        .map(|id| {
            (
                id,
                inter[id as usize] as f64 / union[id as usize].max(1) as f64,
            )
        })
        .collect();
    let miou = if per_material.is_empty() {
        1.0
    } else {
        per_material.iter().map(|m| m.1).sum::<f64>() / per_material.len() as f64
    };
    let (w, h) = (pred.width as usize, pred.height as usize);
    let (bp, bt) = (boundary(&pred.ids, w, h), boundary(&truth.ids, w, h));
    let (np, nt) = (
        bp.iter().filter(|&&v| v).count(),
        bt.iter().filter(|&&v| v).count(),
    );
    let boundary_f = if np == 0 && nt == 0 {
        1.0
    } else if np == 0 || nt == 0 {
        0.0
    } else {
        let (dp, dt) = (dilate(&bp, w, h, tolerance), dilate(&bt, w, h, tolerance));
        let precision = bp.iter().zip(&dt).filter(|(a, b)| **a && **b).count() as f64 / np as f64;
        let recall = bt.iter().zip(&dp).filter(|(a, b)| **a && **b).count() as f64 / nt as f64;
        if precision + recall > 0.0 {
            2.0 * precision * recall / (precision + recall)
        } else {
            0.0
        }
    };
    Ok(LabelScores {
        miou,
        boundary_f,
        per_material,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec4;
    use proptest::prelude::*;

    #[test]
    fn known_error_gives_known_psnr() {
        let mut a = LinearImage::new(2, 1);
        let mut b = LinearImage::new(2, 1);
        a.data[0] = Vec4::new(1.0, 1.0, 1.0, 1.0);
        b.data[0] = Vec4::new(0.0, 1.0, 1.0, 1.0);
        // One channel of three wrong by 1 on the one foreground pixel: MSE 1/3.
        let p = psnr(&a, &b, &MaskParams::default())
            .expect("same size")
            .expect("mask");
        assert!((p - 10.0 * 3f64.log10()).abs() < 1e-9, "{p}");
        // Background pixels on both sides are ignored; empty mask is None.
        let e = LinearImage::new(2, 1);
        assert_eq!(psnr(&e, &e, &MaskParams::default()), Ok(None));
        assert_eq!(psnr(&a, &a, &MaskParams::default()), Ok(Some(100.0)));
        assert!(psnr(&a, &LinearImage::new(1, 1), &MaskParams::default()).is_err());
    }

    #[test]
    fn missed_foreground_counts_as_error() {
        let mut a = LinearImage::new(1, 1);
        a.data[0] = Vec4::new(0.5, 0.5, 0.5, 1.0);
        let b = LinearImage::new(1, 1);
        let p = psnr(&a, &b, &MaskParams::default())
            .expect("size")
            .expect("mask");
        assert!(p < 10.0, "{p}");
    }

    #[test]
    fn label_scores_of_known_maps() {
        use crate::labels::LabelMap;
        let mut t = LabelMap::new(10, 10);
        for y in 0..10 {
            for x in 0..10 {
                t.ids[y * 10 + x] = if x < 5 { 1 } else { 2 };
            }
        }
        let s = label_scores(&t, &t, 2).expect("same size");
        assert_eq!((s.miou, s.boundary_f), (1.0, 1.0));
        // Boundary shifted by one texel: IoU drops, boundary F at tolerance 2 stays 1, at 0 it is 0.
        let mut p = t.clone();
        for y in 0..10 {
            p.ids[y * 10 + 5] = 1;
        }
        let s = label_scores(&p, &t, 2).expect("same size");
        assert!(
            (s.per_material[0].1 - 50.0 / 60.0).abs() < 1e-12
                && (s.per_material[1].1 - 40.0 / 50.0).abs() < 1e-12
        );
        assert_eq!(s.boundary_f, 1.0);
        let s0 = label_scores(&p, &t, 0).expect("same size");
        assert!(s0.boundary_f < 0.6, "{}", s0.boundary_f);
        assert!(label_scores(&p, &LabelMap::new(3, 3), 2).is_err());
    }

    #[test]
    fn breakdown_splits_band_and_interior() {
        // A 9×9 figure in a 15×15 image: with radius 1, its outer two rings
        // of pixels and the ring outside it are the band (the ring outside
        // is compared only where the render covers it).
        let (w, h) = (15u32, 15u32);
        let mut a = LinearImage::new(w, h);
        for y in 3..12 {
            for x in 3..12 {
                a.data[(y * w + x) as usize] = Vec4::new(0.5, 0.5, 0.5, 1.0);
            }
        }
        let mut b = a.clone();
        // One interior pixel wrong, one silhouette pixel wrong.
        b.data[(7 * w + 7) as usize] = Vec4::new(0.0, 0.5, 0.5, 1.0);
        b.data[(3 * w + 7) as usize] = Vec4::new(0.5, 0.0, 0.5, 1.0);
        let classes: Vec<u8> = (0..w * h).map(|i| u8::from(i % w < 7) + 1).collect();
        let m = MaskParams::default();
        let e = error_breakdown(&a, &b, &m, 1, Some(&classes)).expect("size");
        assert_eq!(e.all, masked_error(&a, &b, &m).expect("size"));
        // Figure boundary pixels are its outer ring; dilated by 1 that is two rings inside.
        assert_eq!(e.band.count + e.interior.count, e.all.count);
        assert_eq!(e.interior.count, 3 * 5 * 5);
        assert!((e.band.sse - e.interior.sse).abs() < 1e-12 && e.band.sse > 0.0);
        // Column 7 is class 1 (x < 7 → 2): both wrong pixels are class 1.
        assert_eq!(e.per_class[1].sse, e.all.sse);
        assert_eq!(e.per_class[2].sse, 0.0);
        assert_eq!(e.per_class[1].count + e.per_class[2].count, e.all.count);
    }

    #[test]
    fn softness_tells_aliased_from_antialiased_edges() {
        let mut hard = LinearImage::new(8, 8);
        for y in 0..8 {
            for x in 0..4 {
                hard.data[y * 8 + x] = Vec4::new(0.5, 0.5, 0.5, 1.0);
            }
        }
        assert_eq!(silhouette_softness(&hard), Some(0.0));
        let mut soft = hard.clone();
        for y in 0..8 {
            soft.data[y * 8 + 3].w = 0.6;
            soft.data[y * 8 + 4] = Vec4::new(0.1, 0.1, 0.1, 0.3);
        }
        assert_eq!(silhouette_softness(&soft), Some(1.0));
        assert_eq!(silhouette_softness(&LinearImage::new(4, 4)), None);
    }

    proptest! {
        #[test]
        fn psnr_is_symmetric_and_finite(v in prop::collection::vec(0.0f32..1.0, 8), w in prop::collection::vec(0.0f32..1.0, 8)) {
            let mut a = LinearImage::new(2, 1);
            let mut b = LinearImage::new(2, 1);
            a.data = vec![Vec4::new(v[0], v[1], v[2], v[3]), Vec4::new(v[4], v[5], v[6], v[7])];
            b.data = vec![Vec4::new(w[0], w[1], w[2], w[3]), Vec4::new(w[4], w[5], w[6], w[7])];
            let m = MaskParams::default();
            let p = psnr(&a, &b, &m).expect("size");
            prop_assert_eq!(p, psnr(&b, &a, &m).expect("size"));
            if let Some(p) = p {
                prop_assert!(p.is_finite() && p > 0.0);
            }
        }
    }
}
