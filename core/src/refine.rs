//! Silhouette consistency: move a proxy's vertices so that its outline in
//! every capture camera follows the photograph's (alpha = 0.5).
//!
//! A proxy that is off by a centimetre or two covers a band of background
//! pixels along one side of the figure and misses a band of figure along
//! the other; in those bands every view is wrong whatever the textures
//! hold. The photographs say where the outline is. Per iteration, for each
//! vertex on the proxy's outline in a camera (its normal nearly
//! perpendicular to the ray, and within a pixel or two of the proxy's
//! silhouette there), the signed distance from its projection to the
//! photograph's outline (pixels, positive outside the figure) says how far
//! to move it and the distance field's gradient which way: down it, in the
//! image plane, by that many pixel footprints, which does not depend on
//! how the mesh's faces are wound. Each vertex averages what the
//! cameras ask of it, the moves are smoothed over the mesh (so the cameras'
//! outlines pull whole patches, not single vertices) and capped, and the
//! step repeats. Interior vertices follow their neighbours only through the
//! smoothing. With an exact mesh the residuals are zero (to the photographs'
//! anti-aliasing) and nothing moves.

use glam::Vec3;
use rayon::prelude::*;
use thiserror::Error;

use crate::camera::Camera;
use crate::mesh::{Topology, vertex_normals};
use crate::raster::rasterize_camera;
use crate::texture::LinearImage;

/// Parameters of [`refine_silhouettes`].
#[derive(Debug, Clone, PartialEq)]
pub struct RefineParams {
    /// Outer iterations (each re-rasterises every camera).
    pub iterations: usize,
    /// A vertex counts as on a camera's outline where |N·D| is below this.
    pub outline_cos: f32,
    /// … and its projection lies within this many pixels of the proxy's
    /// silhouette in that camera.
    pub outline_px: f32,
    /// Residuals farther than this (pixels) are ignored as mismatches, not
    /// misalignments (another limb's outline, a hole in the alpha).
    pub max_residual_px: f32,
    /// Residuals are shrunk towards zero by this much (pixels): the
    /// distance field is measured between pixel centres, so an exact
    /// outline reads up to about half a pixel off, and moving on that noise
    /// would only shift the texture.
    pub dead_zone_px: f32,
    /// A frame whose outline residual, averaged over its first
    /// observations, is below this (pixels) is left as it is: that much is
    /// the distance field's own half-pixel error on an exact mesh, and
    /// moving vertices on it only misregisters the textures.
    pub min_residual_px: f32,
    /// Fraction of the averaged move applied per iteration.
    pub step: f32,
    /// Jacobi smoothing passes over the mesh's vertex graph per iteration.
    pub smoothing: usize,
    /// Largest move per vertex per iteration, in metres.
    pub max_move: f32,
}

impl Default for RefineParams {
    fn default() -> Self {
        Self {
            iterations: 4,
            outline_cos: 0.35,
            outline_px: 2.0,
            max_residual_px: 6.0,
            dead_zone_px: 0.0,
            min_residual_px: 0.75,
            step: 0.7,
            smoothing: 3,
            max_move: 0.02,
        }
    }
}

/// Why a refinement could not run.
#[derive(Debug, Error, PartialEq)]
pub enum RefineError {
    /// Images and cameras disagree in number or size.
    #[error("{cameras} cameras but {images} images, or an image of the wrong size")]
    Images {
        /// Cameras given.
        cameras: usize,
        /// Images given.
        images: usize,
    },
    /// Positions do not match the topology.
    #[error("{got} vertex positions for a topology of {want}")]
    VertexCount {
        /// Positions given.
        got: usize,
        /// Positions expected.
        want: usize,
    },
}

/// What a refinement did.
#[derive(Debug, Clone, PartialEq)]
pub struct RefineReport {
    /// Mean |residual| (pixels) over outline observations, per iteration,
    /// before each step.
    pub residual_px: Vec<f32>,
    /// Outline observations (vertex, camera) in the first iteration.
    pub observations: usize,
    /// Largest total move of a vertex (metres).
    pub max_moved: f32,
}

/// Signed distance (pixels) from each pixel centre to the outline of
/// `inside`: positive outside, negative inside; two-pass chamfer with
/// weights 1 and √2 on a `w`×`h` grid, measured to the mid-point between a
/// pixel and its neighbour across the outline.
fn signed_distance(inside: &[bool], w: usize, h: usize) -> Vec<f32> {
    let dist_to = |target: bool| -> Vec<f32> {
        let mut d: Vec<f32> = inside
            .iter()
            .map(|&v| if v == target { 0.0 } else { f32::INFINITY })
            .collect();
        let s2 = std::f32::consts::SQRT_2;
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let mut v = d[i];
                if x > 0 {
                    v = v.min(d[i - 1] + 1.0);
                }
                if y > 0 {
                    v = v.min(d[i - w] + 1.0);
                    if x > 0 {
                        v = v.min(d[i - w - 1] + s2);
                    }
                    if x + 1 < w {
                        v = v.min(d[i - w + 1] + s2);
                    }
                }
                d[i] = v;
            }
        }
        for y in (0..h).rev() {
            for x in (0..w).rev() {
                let i = y * w + x;
                let mut v = d[i];
                if x + 1 < w {
                    v = v.min(d[i + 1] + 1.0);
                }
                if y + 1 < h {
                    v = v.min(d[i + w] + 1.0);
                    if x + 1 < w {
                        v = v.min(d[i + w + 1] + s2);
                    }
                    if x > 0 {
                        v = v.min(d[i + w - 1] + s2);
                    }
                }
                d[i] = v;
            }
        }
        d
    };
    let to_in = dist_to(true);
    let to_out = dist_to(false);
    inside
        .iter()
        .zip(to_in.iter().zip(&to_out))
        .map(|(&v, (&a, &b))| if v { 0.5 - b } else { a - 0.5 })
        .collect()
}

/// Bilinear sample of a per-pixel field at pixel coordinates (u, v).
fn sample(field: &[f32], w: usize, h: usize, u: f32, v: f32) -> Option<f32> {
    let tp = crate::texture::taps(w as u32, h as u32, u, v)?;
    let mut acc = 0.0;
    for (i, wt) in tp {
        if !field[i].is_finite() {
            return None;
        }
        acc += field[i] * wt;
    }
    Some(acc)
}

/// Each vertex's neighbours along triangle edges.
fn vertex_graph(n: usize, tris: &[[u32; 3]]) -> Vec<Vec<u32>> {
    let mut g: Vec<Vec<u32>> = vec![Vec::new(); n];
    for t in tris {
        for k in 0..3 {
            let (a, b) = (t[k] as usize, t[(k + 1) % 3] as usize);
            if a < n && b < n && a != b {
                g[a].push(b as u32);
                g[b].push(a as u32);
            }
        }
    }
    for v in &mut g {
        v.sort_unstable();
        v.dedup();
    }
    g
}

/// Moves `positions` so the proxy's outlines follow the photographs'
/// (see the module documentation). `cameras` and `photos` are the capture
/// cameras and their images (alpha = figure coverage).
pub fn refine_silhouettes(
    topo: &Topology,
    positions: &[Vec3],
    cameras: &[Camera],
    photos: &[LinearImage],
    params: &RefineParams,
) -> Result<(Vec<Vec3>, RefineReport), RefineError> {
    if positions.len() != topo.vertex_count {
        return Err(RefineError::VertexCount {
            got: positions.len(),
            want: topo.vertex_count,
        });
    }
    if cameras.len() != photos.len()
        || cameras
            .iter()
            .zip(photos)
            .any(|(c, p)| c.width != p.width || c.height != p.height)
    {
        return Err(RefineError::Images {
            cameras: cameras.len(),
            images: photos.len(),
        });
    }
    let photo_sdf: Vec<Vec<f32>> = photos
        .par_iter()
        .map(|p| {
            let inside: Vec<bool> = p.data.iter().map(|c| c.w >= 0.5).collect();
            signed_distance(&inside, p.width as usize, p.height as usize)
        })
        .collect();
    let graph = vertex_graph(positions.len(), &topo.tris);
    let mut pos = positions.to_vec();
    let mut report = RefineReport {
        residual_px: Vec::new(),
        observations: 0,
        max_moved: 0.0,
    };
    for it in 0..params.iterations {
        let normals = vertex_normals(&pos, &topo.tris);
        // Per camera: each vertex's requested move (metres) and residual.
        let asks: Vec<Vec<Option<(Vec3, f32)>>> = cameras
            .par_iter()
            .zip(&photo_sdf)
            .map(|(cam, sdf)| {
                let vb = rasterize_camera(cam, &pos, &topo.tris);
                let (w, h) = (cam.width as usize, cam.height as usize);
                let covered: Vec<bool> = vb.depth.iter().map(|d| d.is_finite()).collect();
                // Distance to the proxy's own outline, to find outline vertices.
                let own = signed_distance(&covered, w, h);
                let centre = cam.centre();
                let focal = cam.fx.max(cam.fy);
                let pose = cam.camera_to_world();
                let (right, up) = (pose.x_axis.truncate(), pose.y_axis.truncate());
                pos.iter()
                    .zip(&normals)
                    .map(|(&p, &n)| {
                        let d = (centre - p).normalize_or_zero();
                        let cos = n.dot(d);
                        if cos.abs() >= params.outline_cos || n == Vec3::ZERO {
                            return None;
                        }
                        let (u, v, depth) = cam.project(p)?;
                        if sample(&own, w, h, u, v)?.abs() > params.outline_px {
                            return None;
                        }
                        // Visible: not behind the proxy's surface there.
                        let (xi, yi) = (u.floor() as usize, v.floor() as usize);
                        let zbuf = vb.depth[yi.min(h - 1) * w + xi.min(w - 1)];
                        if zbuf.is_finite() && depth > zbuf * 1.01 + 0.01 {
                            return None;
                        }
                        let r = sample(sdf, w, h, u, v)?;
                        if r.abs() > params.max_residual_px {
                            return None;
                        }
                        // Down the photograph's distance field onto its outline:
                        // its gradient, in the image plane, lifted to the
                        // camera's right and up axes (image rows run down).
                        let gx = sample(sdf, w, h, u + 1.0, v)? - sample(sdf, w, h, u - 1.0, v)?;
                        let gy = sample(sdf, w, h, u, v + 1.0)? - sample(sdf, w, h, u, v - 1.0)?;
                        let g = glam::Vec2::new(gx, gy);
                        if g.length() < 0.5 {
                            return None;
                        }
                        let g = g.normalize();
                        let out = right * g.x - up * g.y;
                        let r_moved = r.signum() * (r.abs() - params.dead_zone_px).max(0.0);
                        Some((-out * (r_moved * depth / focal), r.abs()))
                    })
                    .collect()
            })
            .collect();
        let mut moves = vec![Vec3::ZERO; pos.len()];
        let mut residual = (0.0f64, 0usize);
        for (vi, m) in moves.iter_mut().enumerate() {
            let mut sum = Vec3::ZERO;
            let mut k = 0;
            for a in &asks {
                if let Some((mv, r)) = a[vi] {
                    sum += mv;
                    k += 1;
                    residual.0 += f64::from(r);
                    residual.1 += 1;
                }
            }
            if k > 0 {
                *m = sum / k as f32;
            }
        }
        let mean = (residual.0 / residual.1.max(1) as f64) as f32;
        report.residual_px.push(mean);
        if it == 0 {
            report.observations = residual.1;
            if mean < params.min_residual_px {
                break;
            }
        }
        // Smooth: observed vertices keep half their own ask, all take the
        // mean of their neighbours' for the rest.
        let observed: Vec<bool> = moves.iter().map(|m| *m != Vec3::ZERO).collect();
        for _ in 0..params.smoothing {
            let prev = moves.clone();
            for (vi, m) in moves.iter_mut().enumerate() {
                let nb = &graph[vi];
                if nb.is_empty() {
                    continue;
                }
                let mean = nb.iter().map(|&j| prev[j as usize]).sum::<Vec3>() / nb.len() as f32;
                *m = if observed[vi] {
                    (prev[vi] + mean) * 0.5
                } else {
                    mean
                };
            }
        }
        for (p, m) in pos.iter_mut().zip(&moves) {
            let mv = *m * params.step;
            let len = mv.length();
            if len.is_finite() && len > 0.0 {
                *p += mv * (len.min(params.max_move) / len);
            }
        }
    }
    report.max_moved = pos
        .iter()
        .zip(positions)
        .map(|(a, b)| a.distance(*b))
        .fold(0.0f32, f32::max);
    Ok((pos, report))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::parse_obj;

    /// A UV sphere of `radius` centred at the origin.
    fn sphere(radius: f32) -> (Topology, Vec<Vec3>) {
        let (rings, segs) = (12, 24);
        let mut obj = String::new();
        for r in 0..=rings {
            let th = std::f32::consts::PI * r as f32 / rings as f32;
            for s in 0..segs {
                let ph = std::f32::consts::TAU * s as f32 / segs as f32;
                obj += &format!(
                    "v {} {} {}\n",
                    radius * th.sin() * ph.cos(),
                    radius * th.cos(),
                    radius * th.sin() * ph.sin()
                );
            }
        }
        obj += "vt 0.5 0.5\n";
        for r in 0..rings {
            for s in 0..segs {
                let a = r * segs + s + 1;
                let b = r * segs + (s + 1) % segs + 1;
                let c = a + segs;
                let d = b + segs;
                obj += &format!("f {a}/1 {c}/1 {b}/1\nf {b}/1 {c}/1 {d}/1\n");
            }
        }
        let o = parse_obj(&obj).expect("sphere");
        (o.topology, o.positions)
    }

    fn ring(n: usize) -> Vec<Camera> {
        (0..n)
            .map(|i| {
                let a = i as f32 * std::f32::consts::TAU / n as f32;
                Camera::look_at(
                    format!("c{i}"),
                    96,
                    96,
                    0.6,
                    Vec3::new(a.sin() * 3.0, 0.5, a.cos() * 3.0),
                    Vec3::ZERO,
                )
                .expect("cam")
            })
            .collect()
    }

    /// Alpha of the true shape as each camera sees it.
    fn photos(cams: &[Camera], topo: &Topology, truth: &[Vec3]) -> Vec<LinearImage> {
        cams.iter()
            .map(|c| {
                let vb = rasterize_camera(c, truth, &topo.tris);
                let mut img = LinearImage::new(c.width, c.height);
                for (p, d) in img.data.iter_mut().zip(&vb.depth) {
                    if d.is_finite() {
                        *p = glam::Vec4::new(0.5, 0.5, 0.5, 1.0);
                    }
                }
                img
            })
            .collect()
    }

    fn iou(cams: &[Camera], topo: &Topology, a: &[Vec3], b: &[Vec3]) -> f64 {
        let (mut inter, mut uni) = (0usize, 0usize);
        for c in cams {
            let va = rasterize_camera(c, a, &topo.tris);
            let vb = rasterize_camera(c, b, &topo.tris);
            for (x, y) in va.depth.iter().zip(&vb.depth) {
                let (x, y) = (x.is_finite(), y.is_finite());
                inter += usize::from(x && y);
                uni += usize::from(x || y);
            }
        }
        inter as f64 / uni as f64
    }

    #[test]
    fn an_inflated_proxy_shrinks_to_the_photographs() {
        let (topo, truth) = sphere(0.5);
        let proxy: Vec<Vec3> = truth.iter().map(|p| *p * 1.06).collect();
        let cams = ring(8);
        let imgs = photos(&cams, &topo, &truth);
        let before = iou(&cams, &topo, &proxy, &truth);
        let (refined, report) =
            refine_silhouettes(&topo, &proxy, &cams, &imgs, &RefineParams::default())
                .expect("refine");
        let after = iou(&cams, &topo, &refined, &truth);
        assert!(report.observations > 50, "{report:?}");
        assert!(after > before + 0.03, "IoU {before} → {after}");
        assert!(
            report.residual_px.last() < report.residual_px.first(),
            "{report:?}"
        );
        assert!(refined.iter().all(|p| p.is_finite()));
    }

    #[test]
    fn an_exact_proxy_stays_put() {
        let (topo, truth) = sphere(0.5);
        let cams = ring(8);
        let imgs = photos(&cams, &topo, &truth);
        let (refined, report) =
            refine_silhouettes(&topo, &truth, &cams, &imgs, &RefineParams::default())
                .expect("refine");
        // Rasterised outlines match to the pixel: moves stay below a pixel footprint (3 m / 160 px).
        assert!(report.max_moved < 0.01, "{report:?}");
        assert!(iou(&cams, &topo, &refined, &truth) > 0.98);
    }

    #[test]
    fn mismatched_inputs_are_refused() {
        let (topo, truth) = sphere(0.5);
        let cams = ring(2);
        let imgs = photos(&cams, &topo, &truth);
        assert!(matches!(
            refine_silhouettes(&topo, &truth, &cams, &imgs[..1], &RefineParams::default()),
            Err(RefineError::Images { .. })
        ));
        assert!(matches!(
            refine_silhouettes(&topo, &truth[1..], &cams, &imgs, &RefineParams::default()),
            Err(RefineError::VertexCount { .. })
        ));
    }

    #[test]
    fn signed_distance_is_half_a_pixel_at_the_outline() {
        let inside: Vec<bool> = (0..10).map(|x| x < 5).collect();
        let d = signed_distance(&inside, 10, 1);
        assert_eq!(d[4], -0.5);
        assert_eq!(d[5], 0.5);
        assert_eq!(d[0], -4.5);
        assert_eq!(d[9], 4.5);
    }
}
