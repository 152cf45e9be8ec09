//! Layered view-dependent texture maps (LFVVR): per frame, λ texture layers
//! in UV space where layer i holds, per texel, the colour seen by the i-th
//! best capture camera, with that camera in the alpha channel (the camera
//! map: 0 = no data, else capture-camera index + 1).
//!
//! Cameras are scored per texel by `v_c · (N·D_c)`: visibility from a depth
//! test against the camera's own depth map, times the cosine between the
//! surface normal and the direction to the camera.
//!
//! The UV rasterisation ([`UvAtlas`]) depends only on the topology, so it is
//! built once per sequence and reused for every frame.

use glam::{Vec3, Vec4};
use image::RgbaImage;
use rayon::prelude::*;
use thiserror::Error;

use crate::camera::Camera;
use crate::color;
use crate::mesh::{Topology, open_triangles, vertex_normals};
use crate::raster::{NO_TRI, VisBuffer, rasterize_camera, rasterize_uv};
use crate::texture::{LinearImage, taps};

/// Largest number of layers a stack may hold.
pub const MAX_LAYERS: usize = 8;
/// Largest number of capture cameras a camera map can name (alpha 1..=255).
pub const MAX_CAMERAS: usize = 254;

/// Why layers could not be built.
#[derive(Debug, Error, PartialEq)]
pub enum LayerError {
    /// λ outside 1..=MAX_LAYERS.
    #[error("layer count {0} must be between 1 and {MAX_LAYERS}")]
    BadLayerCount(usize),
    /// Too many or no cameras.
    #[error("{0} capture cameras: need between 1 and {MAX_CAMERAS}")]
    BadCameraCount(usize),
    /// Images and cameras disagree.
    #[error("camera `{name}` is {cw}x{ch} but its image is {iw}x{ih}")]
    ImageSize {
        /// Camera name.
        name: String,
        /// Camera width.
        cw: u32,
        /// Camera height.
        ch: u32,
        /// Image width.
        iw: u32,
        /// Image height.
        ih: u32,
    },
    /// Positions do not match the topology.
    #[error("{got} vertex positions for a topology of {want}")]
    VertexCount {
        /// Positions given.
        got: usize,
        /// Positions expected.
        want: usize,
    },
    /// The atlas was built for another size or topology.
    #[error("UV atlas does not match this topology")]
    AtlasMismatch,
    /// Texture size zero or too large.
    #[error("UV size {0} must be between 1 and 16384")]
    BadUvSize(u32),
}

/// Parameters of [`build_layers`].
#[derive(Debug, Clone, PartialEq)]
pub struct LayerParams {
    /// Number of layers λ to keep (the method uses 4 for 8 cameras).
    pub layers: usize,
    /// Depth-test tolerance as a fraction of the distance to the camera:
    /// absorbs depth-map quantisation without letting the back of a thin
    /// part (an arm, a few cm thick) pass as visible.
    pub depth_bias_rel: f32,
    /// Depth-test tolerance in pixel footprints times the tangent of the
    /// viewing angle: a tilted surface changes depth by that much between
    /// the texel's point and the neighbouring pixel centres it is tested at.
    pub depth_bias_slope: f32,
    /// Largest tangent of the viewing angle used in the slope term, so
    /// grazing views do not get an unbounded tolerance.
    pub max_slope: f32,
    /// Smallest `N·D` for a camera to count: grazing views smear texture.
    pub min_cos: f32,
    /// Smallest share of the bilinear footprint that must pass the depth
    /// test and lie on the figure (image alpha) for a sample to count.
    pub min_coverage: f32,
    /// On open pieces of surface (see [`crate::mesh::open_triangles`]: a
    /// wing, a cloak) score cameras by |N·D| instead of N·D, so a camera
    /// seeing the sheet from behind still textures it. Closed pieces are
    /// one-sided: a camera behind them is rejected before any lookup.
    pub two_sided: bool,
}

impl Default for LayerParams {
    fn default() -> Self {
        Self {
            layers: 4,
            depth_bias_rel: 0.004,
            depth_bias_slope: 1.5,
            max_slope: 4.0,
            min_cos: 0.05,
            min_coverage: 0.5,
            two_sided: true,
        }
    }
}

/// Texel-to-surface map of a topology at one texture size, with the gutter
/// plan that fills texels around the charts.
#[derive(Debug, Clone)]
pub struct UvAtlas {
    /// Texture width and height in texels.
    pub size: u32,
    /// Texels whose centre lies in a triangle.
    pub texels: VisBuffer,
    /// Indices of covered texels, in row order.
    pub covered: Vec<u32>,
    /// Gutter fill: (destination texel, source covered texel), nearest first.
    pub gutter: Vec<(u32, u32)>,
    /// Per triangle: part of an open piece of surface, seen from both sides.
    pub open: Vec<bool>,
    tri_count: usize,
}

impl UvAtlas {
    /// Rasterises the charts at `size`² and plans a gutter of `gutter_width`
    /// texels (8-connected distance) around them.
    pub fn new(topo: &Topology, size: u32, gutter_width: u32) -> Result<Self, LayerError> {
        if size == 0 || size > 16384 {
            return Err(LayerError::BadUvSize(size));
        }
        let texels = rasterize_uv(&topo.uvs, &topo.tri_uvs, size, size);
        let covered: Vec<u32> = (0..texels.tri.len() as u32)
            .filter(|&i| texels.tri[i as usize] != NO_TRI)
            .collect();
        let gutter = plan_gutter(&texels.tri, size, gutter_width);
        Ok(Self {
            size,
            texels,
            covered,
            gutter,
            open: open_triangles(&topo.tris),
            tri_count: topo.tris.len(),
        })
    }
}

/// Texel pairs that are neighbours on the surface but apart in the atlas:
/// along every edge shared by two triangles whose texture coordinates
/// differ (a UV seam), the texels under the same surface point on either
/// side, on a `width` × `height` texel grid. Labels must not tear across
/// these.
#[must_use]
pub fn seam_pairs(topo: &Topology, width: u32, height: u32) -> Vec<(u32, u32)> {
    use std::collections::HashMap;
    let mut first: HashMap<(u32, u32), (glam::Vec2, glam::Vec2)> = HashMap::new();
    let mut out = Vec::new();
    let texel = |uv: glam::Vec2| -> Option<u32> {
        let p = crate::raster::uv_to_texel(uv, width, height);
        let (x, y) = (p.x.floor(), p.y.floor());
        (x >= 0.0 && y >= 0.0 && x < width as f32 && y < height as f32)
            .then(|| y as u32 * width + x as u32)
    };
    let size = width.max(height);
    for (t, tu) in topo.tris.iter().zip(&topo.tri_uvs) {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let (ua, ub) = (topo.uvs[tu[k] as usize], topo.uvs[tu[(k + 1) % 3] as usize]);
            // Orient by vertex index so both triangles walk the edge the same way.
            let (key, uv) = if a < b {
                ((a, b), (ua, ub))
            } else {
                ((b, a), (ub, ua))
            };
            match first.get(&key) {
                None => {
                    first.insert(key, uv);
                }
                Some(&(pa, pb)) => {
                    if (pa - uv.0).length() < 1e-6 && (pb - uv.1).length() < 1e-6 {
                        continue;
                    }
                    let len = ((pb - pa).length().max((uv.1 - uv.0).length()) * size as f32).ceil()
                        as usize
                        + 1;
                    for s in 0..=len {
                        let f = s as f32 / len as f32;
                        if let (Some(i), Some(j)) =
                            (texel(pa.lerp(pb, f)), texel(uv.0.lerp(uv.1, f)))
                            && i != j
                        {
                            out.push((i.min(j), i.max(j)));
                        }
                    }
                }
            }
        }
    }
    out.sort_unstable();
    out.dedup();
    out
}

/// Breadth-first rings around covered texels: each gutter texel copies the
/// source of the neighbour that reached it first.
fn plan_gutter(tri: &[u32], size: u32, width: u32) -> Vec<(u32, u32)> {
    let n = size as usize;
    let mut src: Vec<u32> = (0..tri.len() as u32)
        .map(|i| {
            if tri[i as usize] != NO_TRI {
                i
            } else {
                u32::MAX
            }
        })
        .collect();
    let mut frontier: Vec<u32> = (0..tri.len() as u32)
        .filter(|&i| tri[i as usize] != NO_TRI)
        .collect();
    let mut out = Vec::new();
    for _ in 0..width {
        let mut next = Vec::new();
        for &i in &frontier {
            let (x, y) = ((i as usize % n) as i64, (i as usize / n) as i64);
            for (dx, dy) in [
                (1, 0),
                (-1, 0),
                (0, 1),
                (0, -1),
                (1, 1),
                (1, -1),
                (-1, 1),
                (-1, -1),
            ] {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= n as i64 || ny >= n as i64 {
                    continue;
                }
                let j = ny as usize * n + nx as usize;
                if src[j] == u32::MAX {
                    src[j] = src[i as usize];
                    out.push((j as u32, src[j]));
                    next.push(j as u32);
                }
            }
        }
        if next.is_empty() {
            break;
        }
        frontier = next;
    }
    out
}

/// λ texture layers of one frame: RGBA8, sRGB colour, camera map in alpha.
#[derive(Debug, Clone, PartialEq)]
pub struct LayerStack {
    /// Texture size in texels (square).
    pub size: u32,
    /// Number of capture cameras the camera maps refer to.
    pub cameras: usize,
    /// Layer 0 holds the best camera per texel, layer 1 the second best, …
    pub layers: Vec<RgbaImage>,
}

impl LayerStack {
    /// Share of covered-or-gutter texels that hold data in each layer.
    #[must_use]
    pub fn fill_ratio(&self) -> Vec<f32> {
        let base = self
            .layers
            .first()
            .map(|l| l.pixels().filter(|p| p.0[3] != 0).count())
            .unwrap_or(0);
        self.layers
            .iter()
            .map(|l| {
                let n = l.pixels().filter(|p| p.0[3] != 0).count();
                if base == 0 {
                    0.0
                } else {
                    n as f32 / base as f32
                }
            })
            .collect()
    }

    /// The first `n` layers (all of them if `n` is larger).
    #[must_use]
    pub fn truncated(&self, n: usize) -> LayerStack {
        LayerStack {
            size: self.size,
            cameras: self.cameras,
            layers: self.layers.iter().take(n.max(1)).cloned().collect(),
        }
    }
}

/// One camera's sample at a texel.
#[derive(Clone, Copy)]
struct Candidate {
    score: f32,
    camera: u8,
    rgb: Vec3,
}

struct CamCtx<'a> {
    cam: &'a Camera,
    centre: Vec3,
    depth: Vec<f32>,
    image: &'a LinearImage,
}

/// Builds λ layers for one frame. `cameras` and `images` are the capture
/// cameras in camera-map order; `positions` the frame's vertices.
pub fn build_layers(
    atlas: &UvAtlas,
    topo: &Topology,
    positions: &[Vec3],
    cameras: &[Camera],
    images: &[LinearImage],
    params: &LayerParams,
) -> Result<LayerStack, LayerError> {
    if params.layers == 0 || params.layers > MAX_LAYERS {
        return Err(LayerError::BadLayerCount(params.layers));
    }
    if cameras.is_empty() || cameras.len() > MAX_CAMERAS || images.len() != cameras.len() {
        return Err(LayerError::BadCameraCount(cameras.len()));
    }
    if positions.len() != topo.vertex_count {
        return Err(LayerError::VertexCount {
            got: positions.len(),
            want: topo.vertex_count,
        });
    }
    if atlas.tri_count != topo.tris.len() {
        return Err(LayerError::AtlasMismatch);
    }
    for (c, img) in cameras.iter().zip(images) {
        if c.width != img.width || c.height != img.height {
            return Err(LayerError::ImageSize {
                name: c.name.clone(),
                cw: c.width,
                ch: c.height,
                iw: img.width,
                ih: img.height,
            });
        }
    }
    let normals = vertex_normals(positions, &topo.tris);
    let ctx: Vec<CamCtx> = cameras
        .par_iter()
        .zip(images)
        .map(|(cam, image)| CamCtx {
            cam,
            centre: cam.centre(),
            depth: rasterize_camera(cam, positions, &topo.tris).depth,
            image,
        })
        .collect();

    let size = atlas.size as usize;
    let nl = params.layers;
    // Each layer is one RGBA8 buffer. Split every layer into the same row
    // bands, so each parallel task owns one band of every layer and writes
    // its texels in place.
    let band_rows = 16usize;
    let band_bytes = band_rows * size * 4;
    let mut bufs: Vec<Vec<u8>> = vec![vec![0u8; size * size * 4]; nl];
    let bands = size.div_ceil(band_rows);
    let mut per_band: Vec<Vec<&mut [u8]>> = (0..bands).map(|_| Vec::with_capacity(nl)).collect();
    for buf in &mut bufs {
        for (b, slice) in buf.chunks_mut(band_bytes).enumerate() {
            per_band[b].push(slice);
        }
    }
    per_band
        .into_par_iter()
        .enumerate()
        .for_each(|(band, mut slices)| {
            let mut cands: Vec<Candidate> = Vec::with_capacity(ctx.len());
            let first = band * band_rows * size;
            let last = ((band + 1) * band_rows * size).min(size * size);
            for i in first..last {
                let t = atlas.texels.tri[i];
                if t == NO_TRI {
                    continue;
                }
                let b = atlas.texels.bary3(i);
                let tri = topo.tris[t as usize].map(|v| v as usize);
                let p =
                    positions[tri[0]] * b[0] + positions[tri[1]] * b[1] + positions[tri[2]] * b[2];
                let n = (normals[tri[0]] * b[0] + normals[tri[1]] * b[1] + normals[tri[2]] * b[2])
                    .normalize_or_zero();
                let two_sided = params.two_sided && atlas.open[t as usize];
                cands.clear();
                for (ci, c) in ctx.iter().enumerate() {
                    if let Some((score, rgb)) = sample_camera(c, p, n, two_sided, params) {
                        cands.push(Candidate {
                            score,
                            camera: ci as u8 + 1,
                            rgb,
                        });
                    }
                }
                // Best score first; ties go to the lower camera index so output is deterministic.
                cands.sort_unstable_by(|a, b| {
                    b.score.total_cmp(&a.score).then(a.camera.cmp(&b.camera))
                });
                let off = (i - first) * 4;
                for (slice, c) in slices.iter_mut().zip(&cands) {
                    slice[off..off + 4].copy_from_slice(&[
                        color::encode_u8(c.rgb.x),
                        color::encode_u8(c.rgb.y),
                        color::encode_u8(c.rgb.z),
                        c.camera,
                    ]);
                }
            }
        });
    bufs.par_iter_mut().for_each(|buf| {
        for &(dst, src) in &atlas.gutter {
            let (d, s) = (dst as usize * 4, src as usize * 4);
            buf.copy_within(s..s + 4, d);
        }
    });
    let layers = bufs
        .into_iter()
        .map(|raw| {
            RgbaImage::from_raw(atlas.size, atlas.size, raw)
                .unwrap_or_else(|| RgbaImage::new(atlas.size, atlas.size))
        })
        .collect();
    Ok(LayerStack {
        size: atlas.size,
        cameras: cameras.len(),
        layers,
    })
}

/// Score and linear colour of camera `c` at surface point `p` with normal
/// `n`, or `None` if it does not see the point well enough.
#[inline]
fn sample_camera(
    c: &CamCtx,
    p: Vec3,
    n: Vec3,
    two_sided: bool,
    params: &LayerParams,
) -> Option<(f32, Vec3)> {
    let to_cam = c.centre - p;
    let facing = n.dot(to_cam);
    // Most rejections are cameras behind a closed surface: decide those
    // before paying for the normalisation.
    if !two_sided && facing <= 0.0 {
        return None;
    }
    let cos = facing.abs() * to_cam.length_recip();
    if cos.is_nan() || cos <= params.min_cos {
        return None;
    }
    let (u, v, depth) = c.cam.project(p)?;
    let tp = taps(c.cam.width, c.cam.height, u, v)?;
    let tan = ((1.0 - cos * cos).max(0.0).sqrt() / cos).min(params.max_slope);
    let footprint = depth / c.cam.fx;
    let bias = params.depth_bias_rel * depth + params.depth_bias_slope * footprint * tan;
    let mut acc = Vec4::ZERO;
    let mut pass = 0.0;
    for (idx, w) in tp {
        // An occluder is a surface nearer than this point by more than the bias.
        if c.depth[idx] >= depth - bias {
            acc += c.image.data[idx] * w;
            pass += w;
        }
    }
    if pass < params.min_coverage || acc.w < params.min_coverage * pass || acc.w <= 0.0 {
        return None;
    }
    Some((cos, acc.truncate() / acc.w))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::parse_obj;
    use proptest::prelude::*;

    /// A unit quad in the z=0 plane facing +Z, UV mapped onto the middle of the atlas.
    fn quad() -> (Topology, Vec<Vec3>) {
        let obj = parse_obj(
            "v -0.5 -0.5 0\nv 0.5 -0.5 0\nv 0.5 0.5 0\nv -0.5 0.5 0\n\
             vt 0.25 0.25\nvt 0.75 0.25\nvt 0.75 0.75\nvt 0.25 0.75\n\
             f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n",
        )
        .expect("valid");
        (obj.topology, obj.positions)
    }

    fn flat_image(cam: &Camera, rgb: Vec3) -> LinearImage {
        let mut img = LinearImage::new(cam.width, cam.height);
        img.data.fill(rgb.extend(1.0));
        img
    }

    #[test]
    fn best_camera_first_and_back_cameras_excluded() {
        let (topo, pos) = quad();
        let front = Camera::look_at("front", 64, 64, 0.9, Vec3::new(0.0, 0.0, 2.0), Vec3::ZERO)
            .expect("cam");
        let oblique =
            Camera::look_at("obl", 64, 64, 0.9, Vec3::new(1.6, 0.0, 1.2), Vec3::ZERO).expect("cam");
        let back = Camera::look_at("back", 64, 64, 0.9, Vec3::new(0.0, 0.0, -2.0), Vec3::ZERO)
            .expect("cam");
        let cams = vec![oblique.clone(), back.clone(), front.clone()];
        let imgs = vec![
            flat_image(&oblique, Vec3::new(0.0, 1.0, 0.0)),
            flat_image(&back, Vec3::new(0.0, 0.0, 1.0)),
            flat_image(&front, Vec3::new(1.0, 0.0, 0.0)),
        ];
        let atlas = UvAtlas::new(&topo, 32, 4).expect("atlas");
        let one_sided = LayerParams {
            layers: 3,
            two_sided: false,
            ..Default::default()
        };
        let stack = build_layers(&atlas, &topo, &pos, &cams, &imgs, &one_sided).expect("layers");
        let centre = stack.layers[0].get_pixel(16, 16).0;
        assert_eq!(centre, [255, 0, 0, 3], "front camera (index 2) is best");
        assert_eq!(stack.layers[1].get_pixel(16, 16).0, [0, 255, 0, 1]);
        assert_eq!(
            stack.layers[2].get_pixel(16, 16).0[3],
            0,
            "back camera sees nothing"
        );
        // Outside the charts and the gutter: no data.
        assert_eq!(stack.layers[0].get_pixel(0, 0).0[3], 0);
        // Gutter: just outside the chart edge, copied from inside.
        assert_eq!(stack.layers[0].get_pixel(16, 7).0, [255, 0, 0, 3]);
        // Two-sided: the back camera textures the sheet too, ranked by |N·D|.
        let two = build_layers(&atlas, &topo, &pos, &cams, &imgs, &LayerParams::default())
            .expect("layers");
        assert_eq!(
            two.layers[0].get_pixel(16, 16).0[3],
            2,
            "front and back cameras tie; lower index first"
        );
        assert_eq!(two.layers[1].get_pixel(16, 16).0[3], 3);
        assert_eq!(two.layers[2].get_pixel(16, 16).0[3], 1);
    }

    #[test]
    fn occluded_texels_are_not_visible() {
        // A second, smaller quad in front of the first hides its centre from the front camera.
        let obj = parse_obj(
            "v -0.5 -0.5 0\nv 0.5 -0.5 0\nv 0.5 0.5 0\nv -0.5 0.5 0\n\
             v -0.2 -0.2 0.05\nv 0.2 -0.2 0.05\nv 0.2 0.2 0.05\nv -0.2 0.2 0.05\n\
             vt 0.0 0.0\nvt 0.5 0.0\nvt 0.5 0.5\nvt 0.0 0.5\nvt 0.5 0.5\nvt 1 0.5\nvt 1 1\nvt 0.5 1\n\
             f 1/1 2/2 3/3\nf 1/1 3/3 4/4\nf 5/5 6/6 7/7\nf 5/5 7/7 8/8\n",
        )
        .expect("valid");
        let front = Camera::look_at("front", 128, 128, 0.9, Vec3::new(0.0, 0.0, 2.0), Vec3::ZERO)
            .expect("cam");
        let img = flat_image(&front, Vec3::ONE);
        let atlas = UvAtlas::new(&obj.topology, 64, 2).expect("atlas");
        let stack = build_layers(
            &atlas,
            &obj.topology,
            &obj.positions,
            &[front],
            &[img],
            &LayerParams::default(),
        )
        .expect("layers");
        let l0 = &stack.layers[0];
        // Big quad's chart is the lower-left quarter (rows 32..64, cols 0..32); its centre is hidden,
        // a 5 cm gap is far above the depth bias, so it must not leak through.
        assert_eq!(l0.get_pixel(16, 48).0[3], 0, "hidden centre");
        assert_eq!(l0.get_pixel(2, 62).0[3], 1, "visible corner");
        // The occluder itself (upper-right quarter) is visible, not self-shadowed.
        assert_eq!(l0.get_pixel(48, 16).0[3], 1);
    }

    #[test]
    fn rejects_bad_input() {
        let (topo, pos) = quad();
        let cam = Camera::look_at("c", 8, 8, 0.9, Vec3::Z * 2.0, Vec3::ZERO).expect("cam");
        let atlas = UvAtlas::new(&topo, 8, 1).expect("atlas");
        let img = LinearImage::new(4, 4);
        let e = build_layers(
            &atlas,
            &topo,
            &pos,
            std::slice::from_ref(&cam),
            &[img],
            &LayerParams::default(),
        );
        assert!(matches!(e, Err(LayerError::ImageSize { .. })));
        let e = build_layers(&atlas, &topo, &pos[..3], &[], &[], &LayerParams::default());
        assert!(matches!(e, Err(LayerError::BadCameraCount(0))));
        let e = build_layers(
            &atlas,
            &topo,
            &pos,
            &[],
            &[],
            &LayerParams {
                layers: 0,
                ..Default::default()
            },
        );
        assert_eq!(e, Err(LayerError::BadLayerCount(0)));
        assert!(UvAtlas::new(&topo, 0, 1).is_err());
    }

    #[test]
    fn seams_pair_texels_across_charts() {
        // Two triangles sharing the edge (1,2) in space but mapped to separate charts.
        let obj = parse_obj(
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\n\
             vt 0.05 0.05\nvt 0.45 0.05\nvt 0.05 0.45\nvt 0.55 0.95\nvt 0.95 0.55\nvt 0.95 0.95\n\
             f 1/1 2/2 3/3\nf 3/4 2/5 4/6\n",
        )
        .expect("valid");
        let pairs = seam_pairs(&obj.topology, 20, 20);
        assert!(pairs.len() >= 8, "{pairs:?}");
        // Every pair joins the first chart (lower-left) to the second (upper-right).
        for &(a, b) in &pairs {
            let (ax, ay, bx, by) = (a % 20, a / 20, b % 20, b / 20);
            let left = |x: u32, y: u32| x < 10 && y >= 10;
            assert!(left(ax, ay) != left(bx, by), "{a} {b}");
        }
        // A mesh without seams has none.
        let (topo, _) = quad();
        assert!(seam_pairs(&topo, 32, 32).is_empty());
    }

    proptest! {
        /// Cameras anywhere (behind, grazing, inside the surface) and any
        /// vertex positions, degenerate ones included: no panic, and every
        /// camera map entry names an existing camera.
        #[test]
        fn any_cameras_give_valid_camera_maps(
            eyes in prop::collection::vec(prop::array::uniform3(-3.0f32..3.0), 1..5),
            jitter in prop::array::uniform12(-0.5f32..0.5),
            collapse in any::<bool>(),
        ) {
            let (topo, mut pos) = quad();
            for (k, p) in pos.iter_mut().enumerate() {
                *p += Vec3::new(jitter[3 * k], jitter[3 * k + 1], jitter[3 * k + 2]);
            }
            if collapse {
                pos[1] = pos[0];
            }
            let cams: Vec<Camera> = eyes
                .iter()
                .filter_map(|e| Camera::look_at("c", 16, 16, 1.0, Vec3::from_array(*e), Vec3::ZERO).ok())
                .collect();
            prop_assume!(!cams.is_empty());
            let imgs: Vec<LinearImage> = cams.iter().map(|c| flat_image(c, Vec3::splat(0.5))).collect();
            let atlas = UvAtlas::new(&topo, 16, 2).expect("atlas");
            let stack = build_layers(&atlas, &topo, &pos, &cams, &imgs, &LayerParams::default()).expect("layers");
            for layer in &stack.layers {
                for px in layer.pixels() {
                    prop_assert!(px.0[3] as usize <= cams.len());
                    if px.0[3] != 0 {
                        prop_assert!((px.0[0] as i32 - 188).abs() <= 1, "{:?}", px);
                    }
                }
            }
            // A camera never appears twice at one texel.
            for i in 0..(16 * 16) {
                let ids: Vec<u8> = stack.layers.iter().map(|l| l.as_raw()[4 * i + 3]).filter(|&a| a != 0).collect();
                let mut d = ids.clone();
                d.sort_unstable();
                d.dedup();
                prop_assert_eq!(d.len(), ids.len());
            }
        }
    }
}
