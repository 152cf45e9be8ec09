//! Bilinear samplers and row helpers shared by every stage of the flow:
//! border-clamped samples of images and flow fields, a sample that refuses
//! positions touching invalid texels, and the rows-per-task rule that keeps
//! rayon's scheduling cost below the work on the tiny coarse levels. They
//! live in one place so that every stage samples by the same conventions
//! (texel centres at integer coordinates, non-finite coordinates reading
//! texel 0).

/// Rows per rayon task so that each task has some thousands of texels:
/// coarse levels are tiny, and one task per row would cost more in
/// scheduling than in work.
pub(super) fn min_rows(w: usize) -> usize {
    (4096 / w.max(1)).max(1)
}

/// Row `y` of a row-major buffer of width `w`, or nothing past the end.
pub(super) fn row_or_empty(v: &[f32], w: usize, y: usize) -> &[f32] {
    row_of(v, w, y).unwrap_or(&[])
}

/// Row `y` of a row-major buffer of width `w`.
pub(super) fn row_of<T>(v: &[T], w: usize, y: usize) -> Option<&[T]> {
    v.get(y * w..y * w + w)
}

/// The four taps and the fractions of a border-clamped bilinear sample at
/// (x, y); a non-finite coordinate reads column or row 0.
fn clamped_taps(w: usize, h: usize, x: f32, y: f32) -> (usize, usize, usize, usize, f32, f32) {
    let fin = |c: f32, n: usize| {
        if c.is_finite() {
            c.clamp(0.0, (n - 1) as f32)
        } else {
            0.0
        }
    };
    let (x, y) = (fin(x, w), fin(y, h));
    let (x0, y0) = (x as usize, y as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    (x0, y0, x1, y1, x - x0 as f32, y - y0 as f32)
}

/// Bilinear sample, border-clamped (non-finite coordinates read texel 0).
pub(super) fn sample_clamped(v: &[f32], w: usize, h: usize, x: f32, y: f32) -> f32 {
    let (x0, y0, x1, y1, fx, fy) = clamped_taps(w, h, x, y);
    let at = |xx: usize, yy: usize| v.get(yy * w + xx).copied().unwrap_or(0.0);
    let top = at(x0, y0) + fx * (at(x1, y0) - at(x0, y0));
    let bot = at(x0, y1) + fx * (at(x1, y1) - at(x0, y1));
    top + fy * (bot - top)
}

/// Bilinear sample that refuses positions outside the image or touching an
/// invalid texel.
pub(super) fn sample_checked(
    v: &[f32],
    m: &[bool],
    w: usize,
    h: usize,
    x: f32,
    y: f32,
) -> Option<f32> {
    if !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f32 && y <= (h - 1) as f32) {
        return None;
    }
    let (x0, y0) = (x as usize, y as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let (p00, p10, p01, p11) = (y0 * w + x0, y0 * w + x1, y1 * w + x0, y1 * w + x1);
    let ok = |p: usize| m.get(p).copied().unwrap_or(false);
    if !(ok(p00) && ok(p10) && ok(p01) && ok(p11)) {
        return None;
    }
    let at = |p: usize| v.get(p).copied().unwrap_or(0.0);
    let top = at(p00) + fx * (at(p10) - at(p00));
    let bot = at(p01) + fx * (at(p11) - at(p01));
    Some(top + fy * (bot - top))
}

/// Bilinear sample of a flow field, border-clamped.
pub(super) fn sample_flow(f: &[[f32; 2]], w: usize, h: usize, x: f32, y: f32) -> [f32; 2] {
    let (x0, y0, x1, y1, fx, fy) = clamped_taps(w, h, x, y);
    let at = |xx: usize, yy: usize| f.get(yy * w + xx).copied().unwrap_or([0.0; 2]);
    let (a, b, c, d) = (at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1));
    let lerp = |k: usize| {
        let top = a[k] + fx * (b[k] - a[k]);
        let bot = c[k] + fx * (d[k] - c[k]);
        top + fy * (bot - top)
    };
    [lerp(0), lerp(1)]
}

/// Weights of the four taps (x0, y0), (x1, y0), (x0, y1), (x1, y1) of a
/// bilinear sample at fractions (`ax`, `ay`) past (x0, y0).
pub(super) fn bilinear_weights(ax: f32, ay: f32) -> [f32; 4] {
    [
        (1.0 - ax) * (1.0 - ay),
        ax * (1.0 - ay),
        (1.0 - ax) * ay,
        ax * ay,
    ]
}
