//! Triangle rasterisation into visibility buffers: per pixel, the nearest
//! triangle and the perspective-correct barycentric coordinates of the
//! pixel centre on it.
//!
//! One sample per pixel centre, with a top-left fill rule so that shared
//! edges are covered exactly once. Triangles crossing the camera's near
//! plane are clipped in camera space, so cameras inside or behind geometry
//! are well defined. Degenerate and non-finite triangles cover nothing.

use glam::{Vec2, Vec3};

use crate::camera::{Camera, NEAR_PLANE};

/// Marks a pixel that no triangle covers.
pub const NO_TRI: u32 = u32::MAX;

/// Per-pixel triangle id, barycentrics and depth.
#[derive(Debug, Clone, PartialEq)]
pub struct VisBuffer {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Triangle index per pixel, [`NO_TRI`] where empty. Row-major.
    pub tri: Vec<u32>,
    /// Barycentric weights of corners 1 and 2 (corner 0 gets the rest).
    pub bary: Vec<[f32; 2]>,
    /// Distance along the view axis (camera buffers) or 0 (UV buffers);
    /// `f32::INFINITY` where empty.
    pub depth: Vec<f32>,
}

impl VisBuffer {
    /// An empty buffer.
    #[must_use]
    pub fn new(width: u32, height: u32) -> Self {
        let n = width as usize * height as usize;
        Self {
            width,
            height,
            tri: vec![NO_TRI; n],
            bary: vec![[0.0; 2]; n],
            depth: vec![f32::INFINITY; n],
        }
    }

    /// Full barycentric triple of pixel `i`.
    #[inline]
    #[must_use]
    pub fn bary3(&self, i: usize) -> [f32; 3] {
        let [b1, b2] = self.bary[i];
        [1.0 - b1 - b2, b1, b2]
    }

    /// Number of covered pixels.
    #[must_use]
    pub fn covered(&self) -> usize {
        self.tri.iter().filter(|&&t| t != NO_TRI).count()
    }
}

/// Calls `f(x, y, b)` for every pixel centre of a `width`×`height` grid
/// inside the screen-space triangle `p`, with linear barycentrics `b`.
/// Pixel (x, y) has its centre at (x + 0.5, y + 0.5).
pub fn for_each_pixel(p: [Vec2; 3], width: u32, height: u32, f: impl FnMut(u32, u32, [f32; 3])) {
    for_each_pixel_in_rect(p, 0..width, 0..height, f);
}

/// [`for_each_pixel`] restricted to the pixels in `cols` × `rows`.
pub fn for_each_pixel_in_rect(
    p: [Vec2; 3],
    cols: std::ops::Range<u32>,
    rows: std::ops::Range<u32>,
    mut f: impl FnMut(u32, u32, [f32; 3]),
) {
    if !p.iter().all(|q| q.is_finite()) {
        return;
    }
    let edge = |a: Vec2, b: Vec2, q: Vec2| (b.x - a.x) * (q.y - a.y) - (b.y - a.y) * (q.x - a.x);
    let area = edge(p[0], p[1], p[2]);
    if area == 0.0 || !area.is_finite() {
        return;
    }
    // Orient so that all three edge functions are positive inside.
    let (q, flipped) = if area < 0.0 {
        ([p[0], p[2], p[1]], true)
    } else {
        (p, false)
    };
    let area = area.abs();
    let min = q[0].min(q[1]).min(q[2]);
    let max = q[0].max(q[1]).max(q[2]);
    let x0 = ((min.x - 0.5).ceil().max(0.0) as i64).max(i64::from(cols.start));
    let y0 = ((min.y - 0.5).ceil().max(0.0) as i64).max(i64::from(rows.start));
    let x1 = ((max.x - 0.5).floor() as i64).min(i64::from(cols.end) - 1);
    let y1 = ((max.y - 0.5).floor() as i64).min(i64::from(rows.end) - 1);
    if x0 > x1 || y0 > y1 {
        return;
    }
    // Top-left rule: an edge owns the pixels exactly on it if it is walked
    // in one fixed direction; the neighbour sharing it walks it the other way.
    let owns = |a: Vec2, b: Vec2| {
        let d = b - a;
        d.y > 0.0 || (d.y == 0.0 && d.x < 0.0)
    };
    let edges = [(q[1], q[2]), (q[2], q[0]), (q[0], q[1])];
    let own = edges.map(|(a, b)| owns(a, b));
    let inv = 1.0 / area;
    for y in y0..=y1 {
        let py = y as f32 + 0.5;
        for x in x0..=x1 {
            let pt = Vec2::new(x as f32 + 0.5, py);
            let mut w = [0.0f32; 3];
            let mut inside = true;
            for k in 0..3 {
                let (a, b) = edges[k];
                let e = edge(a, b, pt);
                if e < 0.0 || (e == 0.0 && !own[k]) {
                    inside = false;
                    break;
                }
                w[k] = e * inv;
            }
            if inside {
                let b = if flipped { [w[0], w[2], w[1]] } else { w };
                f(x as u32, y as u32, b);
            }
        }
    }
}

/// One corner of a (possibly clipped) triangle: camera-space position and
/// its barycentric coordinates on the original triangle.
#[derive(Clone, Copy)]
struct ClipVert {
    pc: Vec3,
    bary: Vec3,
}

/// Clips a triangle to the half space z ≤ -NEAR_PLANE (in front of the camera).
fn clip_near(tri: [ClipVert; 3]) -> Vec<ClipVert> {
    let inside = |v: &ClipVert| v.pc.z <= -NEAR_PLANE;
    let mut out = Vec::with_capacity(4);
    for i in 0..3 {
        let a = tri[i];
        let b = tri[(i + 1) % 3];
        if inside(&a) {
            out.push(a);
        }
        if inside(&a) != inside(&b) {
            // Interpolate from the inside corner whichever way the edge is
            // walked, so both walks of one edge give the same bits.
            let (p, q) = if inside(&a) { (a, b) } else { (b, a) };
            let t = (-NEAR_PLANE - p.pc.z) / (q.pc.z - p.pc.z);
            out.push(ClipVert {
                pc: p.pc.lerp(q.pc, t),
                bary: p.bary.lerp(q.bary, t),
            });
        }
    }
    out
}

/// A triangle (or a piece of one clipped at the near plane) ready to
/// rasterise: screen corners, 1/w per corner and barycentrics on the
/// original triangle.
struct ScreenTri {
    tri: u32,
    screen: [Vec2; 3],
    inv_w: [f32; 3],
    bary: [Vec3; 3],
}

/// The pieces of triangle `ti` in front of the camera, projected.
fn screen_tris(cam: &Camera, pcs: &[Vec3], ti: usize, t: &[u32; 3], out: &mut Vec<ScreenTri>) {
    let Some(v) = t
        .iter()
        .map(|&i| pcs.get(i as usize).copied())
        .collect::<Option<Vec<_>>>()
    else {
        return;
    };
    if v.iter().all(|p| p.z > -NEAR_PLANE) || !v.iter().all(|p| p.is_finite()) {
        return;
    }
    // Zero-area triangles cover nothing; clipping could turn rounding into a sliver.
    if (v[1] - v[0]).cross(v[2] - v[0]) == Vec3::ZERO {
        return;
    }
    let corners = [
        ClipVert {
            pc: v[0],
            bary: Vec3::X,
        },
        ClipVert {
            pc: v[1],
            bary: Vec3::Y,
        },
        ClipVert {
            pc: v[2],
            bary: Vec3::Z,
        },
    ];
    let poly = if v.iter().all(|p| p.z <= -NEAR_PLANE) {
        corners.to_vec()
    } else {
        clip_near(corners)
    };
    for k in 1..poly.len().saturating_sub(1) {
        let sub = [poly[0], poly[k], poly[k + 1]];
        out.push(ScreenTri {
            tri: ti as u32,
            screen: sub.map(|c| {
                let (u, v) = cam.camera_to_pixel(c.pc);
                Vec2::new(u, v)
            }),
            inv_w: sub.map(|c| 1.0 / -c.pc.z),
            bary: sub.map(|c| c.bary),
        });
    }
}

/// Every triangle's pieces in front of `cam`, projected (in parallel; the
/// order of pieces is not the triangles' order).
fn project_pieces(cam: &Camera, positions: &[Vec3], tris: &[[u32; 3]]) -> Vec<ScreenTri> {
    use rayon::prelude::*;
    let pcs: Vec<Vec3> = positions.iter().map(|&p| cam.to_camera(p)).collect();
    tris.par_iter()
        .enumerate()
        .fold(Vec::new, |mut acc, (ti, t)| {
            screen_tris(cam, &pcs, ti, t, &mut acc);
            acc
        })
        .reduce(Vec::new, |mut a, mut b| {
            a.append(&mut b);
            a
        })
}

/// Where [`draw_piece`] writes: buffers holding a `w`-pixel-wide
/// rectangle of the view whose first pixel is (`x0`, `y0`).
struct Target<'a> {
    x0: u32,
    y0: u32,
    w: usize,
    tri: &'a mut [u32],
    bary: &'a mut [[f32; 2]],
    depth: &'a mut [f32],
}

/// Draws piece `p` into the pixels `cols` × `rows` of `t`: nearest surface
/// wins, with perspective-correct barycentrics.
fn draw_piece(
    p: &ScreenTri,
    cols: std::ops::Range<u32>,
    rows: std::ops::Range<u32>,
    t: &mut Target,
) {
    let inv_w = p.inv_w;
    for_each_pixel_in_rect(p.screen, cols, rows, |x, y, b| {
        // Perspective-correct interpolation: attributes over w are linear on screen.
        let s = b[0] * inv_w[0] + b[1] * inv_w[1] + b[2] * inv_w[2];
        if s <= 0.0 {
            return;
        }
        let d = 1.0 / s;
        let i = (y - t.y0) as usize * t.w + (x - t.x0) as usize;
        if d < t.depth[i] {
            let bc = (p.bary[0] * (b[0] * inv_w[0])
                + p.bary[1] * (b[1] * inv_w[1])
                + p.bary[2] * (b[2] * inv_w[2]))
                * d;
            t.depth[i] = d;
            t.tri[i] = p.tri;
            t.bary[i] = [bc.y, bc.z];
        }
    });
}

/// Rows per band of the parallel rasteriser.
const BAND_ROWS: u32 = 32;

/// Rasterises a mesh into `cam`: nearest surface per pixel centre.
///
/// Rows are split into bands rasterised in parallel, each drawing the
/// triangles that reach it in index order, so the result is the same as
/// drawing every triangle in order into one buffer.
#[must_use]
pub fn rasterize_camera(cam: &Camera, positions: &[Vec3], tris: &[[u32; 3]]) -> VisBuffer {
    use rayon::prelude::*;
    let mut buf = VisBuffer::new(cam.width, cam.height);
    let pieces = project_pieces(cam, positions, tris);
    // The bands each piece's bounding box reaches.
    let bands = cam.height.div_ceil(BAND_ROWS) as usize;
    let mut binned: Vec<Vec<u32>> = vec![Vec::new(); bands];
    for (pi, p) in pieces.iter().enumerate() {
        let (lo, hi) = p
            .screen
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), q| {
                (lo.min(q.y), hi.max(q.y))
            });
        if !(lo.is_finite() && hi.is_finite()) || hi < 0.0 || lo > cam.height as f32 {
            continue;
        }
        let first = ((lo.max(0.0) as u32) / BAND_ROWS) as usize;
        let last = ((hi.min(cam.height as f32 - 1.0).max(0.0) as u32) / BAND_ROWS) as usize;
        for b in binned.iter_mut().take(last.min(bands - 1) + 1).skip(first) {
            b.push(pi as u32);
        }
    }
    // Draw in triangle order within each band, whatever order the
    // parallel fold left the pieces in.
    let w = cam.width as usize;
    let band_px = BAND_ROWS as usize * w;
    buf.tri
        .par_chunks_mut(band_px)
        .zip(buf.bary.par_chunks_mut(band_px))
        .zip(buf.depth.par_chunks_mut(band_px))
        .zip(binned.par_iter_mut())
        .enumerate()
        .for_each(|(band, (((tri, bary), depth), list))| {
            list.sort_unstable_by_key(|&pi| (pieces[pi as usize].tri, pi));
            let y0 = band as u32 * BAND_ROWS;
            let rows = y0..(y0 + BAND_ROWS).min(cam.height);
            let mut target = Target {
                x0: 0,
                y0,
                w,
                tri,
                bary,
                depth,
            };
            for &pi in list.iter() {
                draw_piece(
                    &pieces[pi as usize],
                    0..cam.width,
                    rows.clone(),
                    &mut target,
                );
            }
        });
    buf
}

/// A rectangle of pixels: columns `x0..x1`, rows `y0..y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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

/// Rasterises a mesh into `cam` inside each of `rects` (within the image)
/// only: per rect a buffer of its size, equal to that rect of [`rasterize_camera`]'s
/// buffer. For supersampling the few pixels on edges without rasterising
/// the whole view at the fine resolution.
#[must_use]
pub fn rasterize_rects(
    cam: &Camera,
    positions: &[Vec3],
    tris: &[[u32; 3]],
    rects: &[Rect],
) -> Vec<VisBuffer> {
    use rayon::prelude::*;
    let pieces = project_pieces(cam, positions, tris);
    // Bin by a coarse grid over the rects' bounding boxes.
    const CELL: u32 = 32;
    let (gw, gh) = (
        cam.width.div_ceil(CELL) as usize,
        cam.height.div_ceil(CELL) as usize,
    );
    let mut grid: Vec<Vec<u32>> = vec![Vec::new(); gw * gh];
    for (pi, p) in pieces.iter().enumerate() {
        let lo = p.screen[0].min(p.screen[1]).min(p.screen[2]);
        let hi = p.screen[0].max(p.screen[1]).max(p.screen[2]);
        if !(lo.is_finite() && hi.is_finite()) || hi.x < 0.0 || hi.y < 0.0 {
            continue;
        }
        let cx0 = (lo.x.max(0.0) as u32 / CELL) as usize;
        let cy0 = (lo.y.max(0.0) as u32 / CELL) as usize;
        let cx1 = ((hi.x.max(0.0) as u32 / CELL) as usize).min(gw - 1);
        let cy1 = ((hi.y.max(0.0) as u32 / CELL) as usize).min(gh - 1);
        for cy in cy0.min(gh)..=cy1 {
            for cx in cx0.min(gw)..=cx1 {
                grid[cy * gw + cx].push(pi as u32);
            }
        }
    }
    rects
        .par_iter()
        .map(|r| {
            let r = Rect {
                x1: r.x1.min(cam.width),
                y1: r.y1.min(cam.height),
                ..*r
            };
            let (w, h) = (r.x1.saturating_sub(r.x0), r.y1.saturating_sub(r.y0));
            let mut buf = VisBuffer::new(w, h);
            if w == 0 || h == 0 {
                return buf;
            }
            let mut list: Vec<u32> = Vec::new();
            for cy in (r.y0 / CELL) as usize..=(((r.y1 - 1) / CELL) as usize).min(gh - 1) {
                for cx in (r.x0 / CELL) as usize..=(((r.x1 - 1) / CELL) as usize).min(gw - 1) {
                    list.extend(&grid[cy * gw + cx]);
                }
            }
            list.sort_unstable_by_key(|&pi| (pieces[pi as usize].tri, pi));
            list.dedup();
            let mut target = Target {
                x0: r.x0,
                y0: r.y0,
                w: w as usize,
                tri: &mut buf.tri,
                bary: &mut buf.bary,
                depth: &mut buf.depth,
            };
            for &pi in &list {
                draw_piece(&pieces[pi as usize], r.x0..r.x1, r.y0..r.y1, &mut target);
            }
            buf
        })
        .collect()
}

/// Screen position of a texture coordinate in a `width`×`height` texel grid
/// (texel (i, j) has its centre at uv = ((j + 0.5) / W, 1 − (i + 0.5) / H)).
#[inline]
#[must_use]
pub fn uv_to_texel(uv: Vec2, width: u32, height: u32) -> Vec2 {
    Vec2::new(uv.x * width as f32, (1.0 - uv.y) * height as f32)
}

/// Rasterises the texture-space triangles: per texel centre, the triangle
/// that contains it (the last one wins where charts overlap).
#[must_use]
pub fn rasterize_uv(uvs: &[Vec2], tri_uvs: &[[u32; 3]], width: u32, height: u32) -> VisBuffer {
    let mut buf = VisBuffer::new(width, height);
    for (ti, t) in tri_uvs.iter().enumerate() {
        let Some(p) = t
            .iter()
            .map(|&i| uvs.get(i as usize).copied())
            .collect::<Option<Vec<_>>>()
        else {
            continue;
        };
        let screen = [p[0], p[1], p[2]].map(|uv| uv_to_texel(uv, width, height));
        let w = width as usize;
        for_each_pixel(screen, width, height, |x, y, b| {
            let i = y as usize * w + x as usize;
            buf.tri[i] = ti as u32;
            buf.bary[i] = [b[1], b[2]];
            buf.depth[i] = 0.0;
        });
    }
    buf
}

/// The nearest triangle hit by the ray through pixel position (x, y) of
/// `cam` (both sides count): triangle index, barycentrics, distance.
/// For picking in an interactive view, where one ray is cheaper than a
/// visibility buffer.
#[must_use]
pub fn pick(
    cam: &Camera,
    positions: &[Vec3],
    tris: &[[u32; 3]],
    x: f32,
    y: f32,
) -> Option<(u32, [f32; 3], f32)> {
    let (o, d) = cam.pixel_ray(x, y);
    if d == Vec3::ZERO {
        return None;
    }
    let mut best: Option<(u32, [f32; 3], f32)> = None;
    for (ti, t) in tris.iter().enumerate() {
        let (Some(&a), Some(&b), Some(&c)) = (
            positions.get(t[0] as usize),
            positions.get(t[1] as usize),
            positions.get(t[2] as usize),
        ) else {
            continue;
        };
        // Möller–Trumbore.
        let e1 = b - a;
        let e2 = c - a;
        let pv = d.cross(e2);
        let det = e1.dot(pv);
        if det.abs() < 1e-12 || !det.is_finite() {
            continue;
        }
        let inv = 1.0 / det;
        let tv = o - a;
        let u = tv.dot(pv) * inv;
        if !(0.0..=1.0).contains(&u) {
            continue;
        }
        let qv = tv.cross(e1);
        let v = d.dot(qv) * inv;
        if v < 0.0 || u + v > 1.0 {
            continue;
        }
        let dist = e2.dot(qv) * inv;
        if dist > NEAR_PLANE && best.is_none_or(|b| dist < b.2) {
            best = Some((ti as u32, [1.0 - u - v, u, v], dist));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The serial rasteriser the banded one must equal: every piece of
    /// every triangle in order into one buffer.
    fn serial_reference(cam: &Camera, positions: &[Vec3], tris: &[[u32; 3]]) -> VisBuffer {
        let mut buf = VisBuffer::new(cam.width, cam.height);
        let pcs: Vec<Vec3> = positions.iter().map(|&p| cam.to_camera(p)).collect();
        let mut pieces = Vec::new();
        for (ti, t) in tris.iter().enumerate() {
            screen_tris(cam, &pcs, ti, t, &mut pieces);
        }
        let w = cam.width as usize;
        for p in &pieces {
            for_each_pixel(p.screen, cam.width, cam.height, |x, y, b| {
                let s = b[0] * p.inv_w[0] + b[1] * p.inv_w[1] + b[2] * p.inv_w[2];
                if s <= 0.0 {
                    return;
                }
                let d = 1.0 / s;
                let i = y as usize * w + x as usize;
                if d < buf.depth[i] {
                    let bc = (p.bary[0] * (b[0] * p.inv_w[0])
                        + p.bary[1] * (b[1] * p.inv_w[1])
                        + p.bary[2] * (b[2] * p.inv_w[2]))
                        * d;
                    buf.depth[i] = d;
                    buf.tri[i] = p.tri;
                    buf.bary[i] = [bc.y, bc.z];
                }
            });
        }
        buf
    }

    #[test]
    fn rect_raster_equals_the_full_one_inside_each_rect() {
        let cam = camera();
        let positions = tilted_and_front();
        let tris = [[0u32, 1, 2], [3, 4, 5]];
        let full = rasterize_camera(&cam, &positions, &tris);
        let rects = [
            Rect {
                x0: 0,
                y0: 0,
                x1: cam.width,
                y1: cam.height,
            },
            Rect {
                x0: 5,
                y0: 7,
                x1: 30,
                y1: 31,
            },
            Rect {
                x0: 29,
                y0: 0,
                x1: 31,
                y1: 32,
            },
        ];
        let parts = rasterize_rects(&cam, &positions, &tris, &rects);
        for (r, b) in rects.iter().zip(&parts) {
            for y in r.y0..r.y1 {
                for x in r.x0..r.x1 {
                    let i = (y * cam.width + x) as usize;
                    let j = ((y - r.y0) * (r.x1 - r.x0) + (x - r.x0)) as usize;
                    assert_eq!(full.tri[i], b.tri[j], "({x}, {y}) in {r:?}");
                    assert_eq!(full.depth[i], b.depth[j]);
                    assert_eq!(full.bary[i], b.bary[j]);
                }
            }
        }
        assert!(full.covered() > 0);
    }

    proptest::proptest! {
        #[test]
        fn banded_raster_equals_serial(
            pts in proptest::collection::vec(proptest::array::uniform3(-1.5f32..1.5), 3..40),
            tris in proptest::collection::vec(proptest::array::uniform3(0u32..40), 1..30),
            h in 1u32..150,
        ) {
            let cam = Camera::look_at("c", 97, h, 0.9, Vec3::new(0.2, 0.1, 3.0), Vec3::ZERO)
                .expect("camera");
            let positions: Vec<Vec3> = pts.iter().map(|p| Vec3::from_array(*p)).collect();
            let tris: Vec<[u32; 3]> = tris
                .iter()
                .map(|t| t.map(|i| i % positions.len() as u32))
                .collect();
            let a = rasterize_camera(&cam, &positions, &tris);
            let b = serial_reference(&cam, &positions, &tris);
            proptest::prop_assert_eq!(a, b);
        }
    }
    use glam::Mat4;
    use proptest::prelude::*;

    #[test]
    fn shared_edges_are_covered_once() {
        // Two triangles splitting an 8x8 square along its diagonal.
        let mut count = vec![0u8; 64];
        let a = Vec2::new(0.0, 0.0);
        let b = Vec2::new(8.0, 0.0);
        let c = Vec2::new(8.0, 8.0);
        let d = Vec2::new(0.0, 8.0);
        for tri in [[a, b, c], [a, c, d]] {
            for_each_pixel(tri, 8, 8, |x, y, bary| {
                count[(y * 8 + x) as usize] += 1;
                assert!((bary.iter().sum::<f32>() - 1.0).abs() < 1e-5);
            });
        }
        assert!(count.iter().all(|&c| c == 1), "{count:?}");
    }

    #[test]
    fn barycentrics_reproduce_the_pixel_centre() {
        let p = [
            Vec2::new(0.3, 0.2),
            Vec2::new(7.7, 1.1),
            Vec2::new(2.5, 6.9),
        ];
        let mut n = 0;
        for_each_pixel(p, 8, 8, |x, y, b| {
            let q = p[0] * b[0] + p[1] * b[1] + p[2] * b[2];
            assert!((q - Vec2::new(x as f32 + 0.5, y as f32 + 0.5)).length() < 1e-4);
            n += 1;
        });
        assert!(n > 10);
    }

    fn camera() -> Camera {
        Camera::new(
            "c",
            32,
            32,
            32.0,
            32.0,
            16.0,
            16.0,
            Mat4::from_translation(Vec3::new(0.0, 0.0, 2.0)),
        )
        .expect("valid")
    }

    /// A tilted triangle behind a smaller one facing the camera.
    fn tilted_and_front() -> Vec<Vec3> {
        vec![
            Vec3::new(-1.0, -1.0, 0.0),
            Vec3::new(1.0, -1.0, -1.0),
            Vec3::new(0.0, 1.0, 0.5),
            Vec3::new(-0.5, -0.5, 1.0),
            Vec3::new(0.5, -0.5, 1.0),
            Vec3::new(0.0, 0.5, 1.0),
        ]
    }

    #[test]
    fn nearer_triangle_wins_and_bary_is_perspective_correct() {
        let cam = camera();
        // A tilted triangle: perspective-correct bary must map back to a point on it.
        let pos = tilted_and_front();
        let vb = rasterize_camera(&cam, &pos, &[[0, 1, 2], [3, 4, 5]]);
        let centre = (16 * 32 + 16) as usize;
        assert_eq!(vb.tri[centre], 1, "front triangle covers the centre");
        for i in 0..vb.tri.len() {
            if vb.tri[i] == 0 {
                let b = vb.bary3(i);
                let p = pos[0] * b[0] + pos[1] * b[1] + pos[2] * b[2];
                let (u, v, d) = cam.project(p).expect("in front");
                let (x, y) = ((i % 32) as f32 + 0.5, (i / 32) as f32 + 0.5);
                assert!(
                    (u - x).abs() < 1e-3 && (v - y).abs() < 1e-3,
                    "{u},{v} vs {x},{y}"
                );
                assert!((d - vb.depth[i]).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn triangle_through_the_camera_is_clipped() {
        let cam = camera();
        // Crosses the camera plane at z = 2: one corner far behind the camera.
        let pos = vec![
            Vec3::new(-1.0, -0.2, 0.0),
            Vec3::new(1.0, -0.2, 0.0),
            Vec3::new(0.0, 0.2, 10.0),
        ];
        let vb = rasterize_camera(&cam, &pos, &[[0, 1, 2]]);
        assert!(vb.covered() > 0);
        assert!(
            vb.depth
                .iter()
                .all(|d| d.is_infinite() || (*d >= NEAR_PLANE && d.is_finite()))
        );
        // Fully behind: nothing.
        let behind: Vec<Vec3> = pos.iter().map(|p| Vec3::new(p.x, p.y, 5.0)).collect();
        assert_eq!(rasterize_camera(&cam, &behind, &[[0, 1, 2]]).covered(), 0);
    }

    #[test]
    fn pick_agrees_with_the_visibility_buffer() {
        let cam = camera();
        let pos = tilted_and_front();
        let tris = [[0, 1, 2], [3, 4, 5]];
        let vb = rasterize_camera(&cam, &pos, &tris);
        for i in 0..vb.tri.len() {
            let (x, y) = ((i % 32) as f32 + 0.5, (i / 32) as f32 + 0.5);
            let hit = pick(&cam, &pos, &tris, x, y);
            // Pixels exactly on an edge may go either way; compare the interior.
            if let Some((t, b, d)) = hit
                && b.iter().all(|v| *v > 0.02)
            {
                assert_eq!(t, vb.tri[i], "pixel {i}");
                let (o, dir) = cam.pixel_ray(x, y);
                let (_, _, depth) = cam.project(o + dir * d).expect("in front");
                assert!(
                    (depth - vb.depth[i]).abs() < 1e-3,
                    "{depth} vs {}",
                    vb.depth[i]
                );
            }
            if vb.tri[i] == NO_TRI {
                assert!(hit.is_none() || hit.is_some_and(|h| h.1.iter().any(|v| *v < 0.02)));
            }
        }
    }

    #[test]
    fn uv_raster_matches_texel_convention() {
        // One triangle covering the lower-left half of uv space (v up).
        let uvs = [
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(0.0, 1.0),
        ];
        let vb = rasterize_uv(&uvs, &[[0, 1, 2]], 4, 4);
        // Texel (row 3, col 0) is uv (0.125, 0.125): inside. Row 0, col 3 is (0.875, 0.875): outside.
        assert_eq!(vb.tri[12], 0);
        assert_eq!(vb.tri[3], NO_TRI);
    }

    proptest! {
        #[test]
        fn any_finite_triangle_gives_finite_output(
            c in prop::array::uniform9(-5.0f32..5.0),
            eye in prop::array::uniform3(-3.0f32..3.0),
        ) {
            let cam = Camera::look_at("p", 16, 16, 1.0, Vec3::from_array(eye), Vec3::ZERO);
            prop_assume!(cam.is_ok());
            let cam = cam.expect("checked");
            let pos = vec![
                Vec3::new(c[0], c[1], c[2]),
                Vec3::new(c[3], c[4], c[5]),
                Vec3::new(c[6], c[7], c[8]),
            ];
            let vb = rasterize_camera(&cam, &pos, &[[0, 1, 2], [0, 0, 1]]);
            for i in 0..vb.tri.len() {
                if vb.tri[i] != NO_TRI {
                    prop_assert_eq!(vb.tri[i], 0, "degenerate triangle covered a pixel");
                    prop_assert!(vb.depth[i].is_finite() && vb.depth[i] > 0.0);
                    let b = vb.bary3(i);
                    prop_assert!(b.iter().all(|v| v.is_finite() && *v > -1e-3 && *v < 1.0 + 1e-3), "{:?}", b);
                }
            }
        }
    }
}
