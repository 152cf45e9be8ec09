//! The reference renderer: rasterise the proxy into any camera and blend
//! capture cameras from the texture layers, by one of the rules of
//! [`crate::blend`] (the method's Eq. 1, unstructured-lumigraph or
//! natural-neighbour weights).
//!
//! Eq. 1: `R(x) = 1/α · Σ_c I_c(x) · v_c · (N·D_c) · exp(−angle(c, n)² / γ²)`.
//! The method prints the exponent without the minus sign, which would make
//! the farthest camera weigh most; nearer cameras must weigh more, so the
//! exponent here is negative. α normalises the weights to sum to one.
//! `I_c` is camera c's view, reconstructed from the texels of the layers
//! whose camera maps (layer alphas) name c; `v_c` is 1 where some layer
//! holds camera c (visibility was decided when the layers were built).
//!
//! Where none of the cameras has data (α = 0), the pixel falls back to the
//! top layer (the best camera there), and to transparent black where no
//! layer has data: never a division by zero.
//!
//! Anti-aliasing is coverage-aware ([`ViewGeometry::with_samples`]): only
//! pixels on a silhouette or a depth discontinuity are rasterised and
//! shaded at s×s samples; the others are shaded once at the pixel centre,
//! so the interior of a capture view is not blurred and the cost grows
//! with the edges' length, not with s².

use glam::{Vec2, Vec3};
use rayon::prelude::*;
use thiserror::Error;

pub use crate::blend::{BlendRule, nearest_cameras, normalise_weights};
use crate::blend::{natural_weights, ulr_penalty, ulr_weights};
use crate::camera::Camera;
use crate::color;
use crate::layers::{LayerStack, MAX_LAYERS};
use crate::mesh::{Topology, centroid, vertex_normals};
use crate::raster::{NO_TRI, Rect, VisBuffer, rasterize_camera, rasterize_rects, uv_to_texel};
use crate::texture::{LinearImage, taps};

/// How pixels are coloured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BlendMode {
    /// Blend cameras by [`RenderParams::blend`].
    #[default]
    Blend,
    /// The best camera only (the top layer): the baseline of the method's Fig. 3.
    BestCamera,
}

/// Parameters of [`render_view`].
#[derive(Debug, Clone, PartialEq)]
pub struct RenderParams {
    /// Number of capture cameras blended (k): nearest the viewer for Eq. 1,
    /// nearest the viewing ray per pixel for unstructured-lumigraph weights;
    /// natural-neighbour weights choose their own.
    pub k: usize,
    /// Angular fall-off γ of Eq. 1 in radians (0.7 suits a ring of 8).
    pub gamma: f32,
    /// Number of layers used (λ); more than the stack holds means all.
    pub layers: usize,
    /// Blend or best camera.
    pub mode: BlendMode,
    /// How blended cameras are weighed.
    pub blend: BlendRule,
}

impl Default for RenderParams {
    fn default() -> Self {
        Self {
            k: 3,
            gamma: 0.7,
            layers: usize::MAX,
            mode: BlendMode::Blend,
            blend: BlendRule::default(),
        }
    }
}

/// Why a view could not be rendered.
#[derive(Debug, Error, PartialEq)]
pub enum RenderError {
    /// The camera list does not match the stack's camera maps.
    #[error("layer stack names {stack} cameras but {given} were given")]
    CameraCount {
        /// Cameras in the stack.
        stack: usize,
        /// Cameras given.
        given: usize,
    },
    /// Positions do not match the topology.
    #[error("{got} vertex positions for a topology of {want}")]
    VertexCount {
        /// Positions given.
        got: usize,
        /// Positions expected.
        want: usize,
    },
    /// γ must be positive and finite, k at least 1.
    #[error("k must be at least 1 and gamma positive (k {k}, gamma {gamma})")]
    BadParams {
        /// k given.
        k: usize,
        /// γ given.
        gamma: f32,
    },
    /// Samples per pixel must be odd (one of them at the pixel centre).
    #[error("samples per pixel side must be odd and between 1 and {MAX_SAMPLES} (got {0})")]
    BadSamples(u32),
    /// The stack holds no layers.
    #[error("layer stack is empty")]
    EmptyStack,
}

/// Most samples per pixel side of [`ViewGeometry::with_samples`].
pub const MAX_SAMPLES: u32 = 7;

/// A depth step between the samples of one pixel larger than this many
/// pixel footprints makes it an edge pixel: a surface tilted 76° from the
/// viewer (tangent 4) changes depth by 4 footprints across a pixel, so only
/// steeper steps, which are occlusion edges, get supersampled.
pub const EDGE_DEPTH_STEP: f32 = 4.0;

/// One shading sample of a view: where it lands and how much it counts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewSample {
    /// Pixel index (row-major) it contributes to.
    pub pixel: u32,
    /// Its share of the pixel: 1 for a pixel shaded once, 1/s² per sample
    /// of an edge pixel.
    pub weight: f32,
    /// Texture coordinate.
    pub uv: Vec2,
    /// Unit normal, or zero.
    pub normal: Vec3,
    /// World position.
    pub position: Vec3,
}

/// The proxy as seen from one camera: shading samples with texture
/// coordinate, normal and position. Independent of the layers, so one
/// frame's view can be shaded with several stacks or parameters.
#[derive(Debug, Clone)]
pub struct ViewGeometry {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Shading samples, in pixel order.
    pub pixels: Vec<ViewSample>,
    /// Samples per pixel side it was rasterised with.
    pub samples: u32,
    /// The viewer's centre of projection.
    pub eye: Vec3,
    /// Centroid of the mesh: the point Eq. 1's and the natural-neighbour
    /// rule's view angles are measured at.
    pub target: Vec3,
}

impl ViewGeometry {
    /// Rasterises the proxy into `cam`, one sample per pixel centre.
    pub fn new(cam: &Camera, topo: &Topology, positions: &[Vec3]) -> Result<Self, RenderError> {
        Self::with_samples(cam, topo, positions, 1)
    }

    /// Rasterises the proxy into `cam` with `samples`×`samples` per edge
    /// pixel (odd). Pixels off the edges of the one-sample raster (silhouettes
    /// and occlusion edges) keep their one sample at
    /// the centre, exactly as [`ViewGeometry::new`] has them; an edge pixel
    /// keeps each covered sample at weight 1/samples², so its coverage
    /// becomes alpha. Only the tiles holding edges are rasterised at the
    /// fine resolution, so the cost grows with the edges' length.
    pub fn with_samples(
        cam: &Camera,
        topo: &Topology,
        positions: &[Vec3],
        samples: u32,
    ) -> Result<Self, RenderError> {
        if positions.len() != topo.vertex_count {
            return Err(RenderError::VertexCount {
                got: positions.len(),
                want: topo.vertex_count,
            });
        }
        if samples == 0 || samples.is_multiple_of(2) || samples > MAX_SAMPLES {
            return Err(RenderError::BadSamples(samples));
        }
        let normals = vertex_normals(positions, &topo.tris);
        let vb = rasterize_camera(cam, positions, &topo.tris);
        let sample = |vb: &VisBuffer, i: usize, pixel: u32, weight: f32| -> ViewSample {
            let t = vb.tri[i] as usize;
            let b = vb.bary3(i);
            let tv = topo.tris[t];
            let tu = topo.tri_uvs[t];
            let lerp3 = |a: Vec3, bb: Vec3, c: Vec3| a * b[0] + bb * b[1] + c * b[2];
            let uv = topo.uvs[tu[0] as usize] * b[0]
                + topo.uvs[tu[1] as usize] * b[1]
                + topo.uvs[tu[2] as usize] * b[2];
            let normal = lerp3(
                normals[tv[0] as usize],
                normals[tv[1] as usize],
                normals[tv[2] as usize],
            )
            .normalize_or_zero();
            let position = lerp3(
                positions[tv[0] as usize],
                positions[tv[1] as usize],
                positions[tv[2] as usize],
            );
            ViewSample {
                pixel,
                weight,
                uv,
                normal,
                position,
            }
        };
        let (w, h) = (cam.width as usize, cam.height as usize);
        let pixels: Vec<ViewSample> = if samples == 1 {
            (0..vb.tri.len())
                .into_par_iter()
                .filter(|&i| vb.tri[i] != NO_TRI)
                .map(|i| sample(&vb, i, i as u32, 1.0))
                .collect()
        } else {
            let edges = edge_pixels(&vb, cam.fx.max(cam.fy));
            // Tiles of the view holding an edge pixel, rasterised at the
            // fine resolution alone.
            let (tw, th) = (w.div_ceil(EDGE_TILE), h.div_ceil(EDGE_TILE));
            let mut tile_of = vec![u32::MAX; tw * th];
            let mut rects = Vec::new();
            for (i, _) in edges.iter().enumerate().filter(|(_, e)| **e) {
                let t = (i / w / EDGE_TILE) * tw + (i % w) / EDGE_TILE;
                if tile_of[t] == u32::MAX {
                    tile_of[t] = rects.len() as u32;
                    let (x0, y0) = ((t % tw * EDGE_TILE) as u32, (t / tw * EDGE_TILE) as u32);
                    rects.push(Rect {
                        x0: x0 * samples,
                        y0: y0 * samples,
                        x1: (x0 + EDGE_TILE as u32).min(cam.width) * samples,
                        y1: (y0 + EDGE_TILE as u32).min(cam.height) * samples,
                    });
                }
            }
            let fine_cam = cam
                .scaled(samples)
                .map_err(|_| RenderError::BadSamples(samples))?;
            let fine = rasterize_rects(&fine_cam, positions, &topo.tris, &rects);
            let s = samples as usize;
            let wt = 1.0 / (s * s) as f32;
            let rows: Vec<Vec<ViewSample>> = (0..h)
                .into_par_iter()
                .map(|y| {
                    let mut row = Vec::new();
                    for x in 0..w {
                        let i = y * w + x;
                        if !edges[i] {
                            if vb.tri[i] != NO_TRI {
                                row.push(sample(&vb, i, i as u32, 1.0));
                            }
                            continue;
                        }
                        let t = tile_of[(y / EDGE_TILE) * tw + x / EDGE_TILE] as usize;
                        let (r, fb) = (&rects[t], &fine[t]);
                        let rw = (r.x1 - r.x0) as usize;
                        for b in 0..s {
                            for a in 0..s {
                                let j =
                                    (y * s + b - r.y0 as usize) * rw + (x * s + a - r.x0 as usize);
                                if fb.tri[j] != NO_TRI {
                                    row.push(sample(fb, j, i as u32, wt));
                                }
                            }
                        }
                    }
                    row
                })
                .collect();
            rows.concat()
        };
        Ok(Self {
            width: cam.width,
            height: cam.height,
            pixels,
            samples,
            eye: cam.centre(),
            target: centroid(positions),
        })
    }
}

/// Side in pixels of the tiles [`ViewGeometry::with_samples`] rasterises
/// at the fine resolution (those holding an edge pixel).
const EDGE_TILE: usize = 8;

/// Pixels on an edge of a one-sample buffer: those whose coverage differs
/// from one of their 8 neighbours' (a silhouette passes between their
/// centres), or whose depth differs from a covered neighbour's by more than
/// [`EDGE_DEPTH_STEP`] pixel footprints (an occlusion edge).
fn edge_pixels(vb: &VisBuffer, focal: f32) -> Vec<bool> {
    let (w, h) = (vb.width as usize, vb.height as usize);
    (0..w * h)
        .into_par_iter()
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let d = vb.depth[i];
            let covered = d.is_finite();
            let step = EDGE_DEPTH_STEP * d / focal;
            for ny in y.saturating_sub(1)..=(y + 1).min(h - 1) {
                for nx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
                    let dn = vb.depth[ny * w + nx];
                    if dn.is_finite() != covered || (covered && (dn - d).abs() > step) {
                        return true;
                    }
                }
            }
            false
        })
        .collect()
}

/// Most cameras blended per pixel.
pub const MAX_K: usize = 16;

/// Most distinct cameras the taps of one texel can name: four bilinear
/// taps, each naming one camera per layer.
const MAX_GATHERED: usize = 4 * MAX_LAYERS;

#[inline]
fn texel(stack: &LayerStack, l: usize, i: usize) -> [u8; 4] {
    let raw = stack.layers[l].as_raw();
    [raw[4 * i], raw[4 * i + 1], raw[4 * i + 2], raw[4 * i + 3]]
}

#[inline]
fn decode(px: [u8; 4]) -> Vec3 {
    let t = color::decode_table();
    Vec3::new(t[px[0] as usize], t[px[1] as usize], t[px[2] as usize])
}

/// Every camera's view at one texel position: per camera named by some
/// tap's first `nl` camera maps, its colour summed over the taps that hold
/// it and the bilinear weight of those taps.
struct Gathered {
    n: usize,
    id: [u8; MAX_GATHERED],
    rgb: [Vec3; MAX_GATHERED],
    w: [f32; MAX_GATHERED],
}

impl Gathered {
    /// Reads the taps at texel position `xy` once for all cameras.
    #[inline]
    fn at(stack: &LayerStack, nl: usize, xy: Vec2) -> Option<Self> {
        let tp = taps(stack.size, stack.size, xy.x, xy.y)?;
        let mut g = Gathered {
            n: 0,
            id: [0; MAX_GATHERED],
            rgb: [Vec3::ZERO; MAX_GATHERED],
            w: [0.0; MAX_GATHERED],
        };
        for (i, tw) in tp {
            for l in 0..nl {
                let px = texel(stack, l, i);
                let id = px[3];
                if id == 0 {
                    continue;
                }
                let j = match g.id[..g.n].iter().position(|&c| c == id) {
                    Some(j) => j,
                    None => {
                        g.id[g.n] = id;
                        g.n += 1;
                        g.n - 1
                    }
                };
                g.rgb[j] += decode(px) * tw;
                g.w[j] += tw;
            }
        }
        Some(g)
    }

    /// The colour of the j-th gathered camera, if its taps cover half the
    /// footprint: below that the sample is mostly extrapolation across an
    /// edge of the camera's coverage.
    #[inline]
    fn view(&self, j: usize) -> Option<Vec3> {
        (self.w[j] >= 0.5).then(|| self.rgb[j] / self.w[j])
    }

    /// Where camera `cam_id` (1-based) was gathered, if it was.
    #[inline]
    fn find(&self, cam_id: u8) -> Option<usize> {
        self.id[..self.n].iter().position(|&c| c == cam_id)
    }
}

/// The top layer at `xy`, whatever camera each tap holds.
#[inline]
fn top_layer(stack: &LayerStack, xy: Vec2) -> Option<Vec3> {
    let tp = taps(stack.size, stack.size, xy.x, xy.y)?;
    let mut acc = Vec3::ZERO;
    let mut w = 0.0;
    for (i, tw) in tp {
        let px = texel(stack, 0, i);
        if px[3] != 0 {
            acc += decode(px) * tw;
            w += tw;
        }
    }
    (w > 0.0).then(|| acc / w)
}

/// What one view's rule needs once: Eq. 1's nearest cameras, or the
/// natural-neighbour weights of every camera.
enum ViewWeights {
    Paper(Vec<(usize, f32)>),
    Ulr,
    Natural(Vec<f32>),
}

/// Blends the cameras gathered at one sample by `rule`; `None` when no
/// camera with data faces the sample.
#[inline]
fn blend_sample(
    g: &Gathered,
    weights: &ViewWeights,
    centres: &[Vec3],
    k: usize,
    eye: Vec3,
    p: Vec3,
    n: Vec3,
) -> Option<Vec3> {
    let mut rgb = [Vec3::ZERO; MAX_GATHERED];
    let mut w = [0.0f32; MAX_GATHERED];
    let m;
    match weights {
        ViewWeights::Paper(near) => {
            m = near.len();
            for (j, &(c, angular)) in near.iter().enumerate() {
                let cos = n.dot((centres[c] - p).normalize_or_zero());
                if cos > 0.0
                    && let Some(v) = g.find(c as u8 + 1).and_then(|i| g.view(i))
                {
                    rgb[j] = v;
                    w[j] = cos * angular;
                }
            }
        }
        ViewWeights::Natural(nat) => {
            m = g.n;
            for j in 0..g.n {
                let c = g.id[j] as usize - 1;
                let d = (centres[c] - p).normalize_or_zero();
                if n.dot(d) > 0.0
                    && let Some(v) = g.view(j)
                {
                    rgb[j] = v;
                    w[j] = nat[c] * n.dot(d);
                }
            }
            if !w[..m].iter().any(|&x| x > 0.0) {
                return blend_sample(g, &ViewWeights::Ulr, centres, k, eye, p, n);
            }
        }
        ViewWeights::Ulr => {
            let ray = (eye - p).normalize_or_zero();
            let mut theta = [f32::NAN; MAX_GATHERED];
            m = g.n;
            for j in 0..g.n {
                let d = (centres[g.id[j] as usize - 1] - p).normalize_or_zero();
                if n.dot(d) > 0.0
                    && let Some(v) = g.view(j)
                {
                    rgb[j] = v;
                    theta[j] = ulr_penalty(ray, d);
                }
            }
            if !ulr_weights(&theta[..m], k, &mut w[..m]) {
                return None;
            }
        }
    }
    normalise_weights(&mut w[..m]).then(|| (0..m).map(|j| rgb[j] * w[j]).sum())
}

/// Shades a view from a layer stack. `cameras` are the capture cameras in
/// camera-map order. Output: premultiplied linear RGBA, alpha the share of
/// the pixel the proxy covers where some layer has data.
pub fn render_view(
    view: &ViewGeometry,
    stack: &LayerStack,
    cameras: &[Camera],
    params: &RenderParams,
) -> Result<LinearImage, RenderError> {
    if stack.layers.is_empty() {
        return Err(RenderError::EmptyStack);
    }
    if stack.cameras != cameras.len() {
        return Err(RenderError::CameraCount {
            stack: stack.cameras,
            given: cameras.len(),
        });
    }
    if params.k == 0 || params.gamma.is_nan() || params.gamma <= 0.0 || !params.gamma.is_finite() {
        return Err(RenderError::BadParams {
            k: params.k,
            gamma: params.gamma,
        });
    }
    let nl = params.layers.clamp(1, stack.layers.len());
    let k = params.k.min(MAX_K);
    let centres: Vec<Vec3> = cameras.iter().map(Camera::centre).collect();
    let weights = match params.blend {
        BlendRule::Paper => ViewWeights::Paper(nearest_cameras(
            view.eye,
            view.target,
            cameras,
            k,
            params.gamma,
        )),
        BlendRule::Ulr => ViewWeights::Ulr,
        BlendRule::Natural => {
            let dirs: Vec<Vec3> = centres
                .iter()
                .map(|c| (*c - view.target).normalize_or_zero())
                .collect();
            let mut dense = vec![0.0; cameras.len()];
            for (c, w) in natural_weights(view.eye - view.target, &dirs) {
                dense[c] += w;
            }
            ViewWeights::Natural(dense)
        }
    };
    Ok(shade_samples(view, |s| {
        let xy = uv_to_texel(s.uv, stack.size, stack.size);
        // Open sheets are seen from both sides: orient the normal towards the viewer.
        let n = if s.normal.dot(view.eye - s.position) < 0.0 {
            -s.normal
        } else {
            s.normal
        };
        if params.mode == BlendMode::Blend
            && let Some(g) = Gathered::at(stack, nl, xy)
            && let Some(rgb) = blend_sample(&g, &weights, &centres, k, view.eye, s.position, n)
        {
            return Some(rgb);
        }
        top_layer(stack, xy)
    }))
}

/// Shades every sample of `view` with `shade` (linear RGB, or `None` where
/// there is nothing to show) in parallel, and accumulates them by weight
/// into a premultiplied image.
pub fn shade_samples(
    view: &ViewGeometry,
    shade: impl Fn(&ViewSample) -> Option<Vec3> + Sync,
) -> LinearImage {
    // Chunks large enough that scheduling costs far less than shading.
    const CHUNK: usize = 4096;
    let mut colours: Vec<Option<Vec3>> = vec![None; view.pixels.len()];
    colours
        .par_chunks_mut(CHUNK)
        .zip(view.pixels.par_chunks(CHUNK))
        .for_each(|(out, samples)| {
            for (o, s) in out.iter_mut().zip(samples) {
                *o = shade(s);
            }
        });
    let mut out = LinearImage::new(view.width, view.height);
    for (s, c) in view.pixels.iter().zip(colours) {
        if let Some(rgb) = c {
            out.data[s.pixel as usize] += (rgb * s.weight).extend(s.weight);
        }
    }
    out
}

/// Convenience: rasterise and shade in one call.
pub fn render(
    cam: &Camera,
    topo: &Topology,
    positions: &[Vec3],
    stack: &LayerStack,
    cameras: &[Camera],
    params: &RenderParams,
) -> Result<LinearImage, RenderError> {
    render_view(
        &ViewGeometry::new(cam, topo, positions)?,
        stack,
        cameras,
        params,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layers::{LayerParams, UvAtlas, build_layers};
    use crate::mesh::parse_obj;
    use glam::Vec4;
    use proptest::prelude::*;

    fn ring(n: usize) -> Vec<Camera> {
        (0..n)
            .map(|i| {
                let a = i as f32 * std::f32::consts::TAU / n as f32;
                Camera::look_at(
                    format!("c{i}"),
                    48,
                    48,
                    0.9,
                    Vec3::new(a.sin() * 3.0, 0.0, a.cos() * 3.0),
                    Vec3::ZERO,
                )
                .expect("cam")
            })
            .collect()
    }

    #[test]
    fn nearer_cameras_weigh_more() {
        let cams = ring(8);
        let eye = Vec3::new(0.4f32.sin() * 3.0, 0.0, 0.4f32.cos() * 3.0);
        let near = nearest_cameras(eye, Vec3::ZERO, &cams, 3, 0.7);
        assert_eq!(near.iter().map(|n| n.0).collect::<Vec<_>>(), vec![1, 0, 2]);
        assert!(near[0].1 > near[1].1 && near[1].1 > near[2].1, "{near:?}");
        // exp(-angle²/γ²) at 45° − 0.4 rad.
        let a = std::f32::consts::FRAC_PI_4 - 0.4;
        assert!((near[0].1 - (-(a * a) / 0.49).exp()).abs() < 1e-4);
    }

    #[test]
    fn weights_fall_back_when_nothing_contributes() {
        let mut w = [0.0, 0.0];
        assert!(!normalise_weights(&mut w));
        let mut w = [f32::NAN, -1.0];
        assert!(!normalise_weights(&mut w));
        assert_eq!(w, [0.0, 0.0]);
        let mut w = [1.0, 3.0];
        assert!(normalise_weights(&mut w));
        assert_eq!(w, [0.25, 0.75]);
    }

    proptest! {
        #[test]
        fn eq1_weights_are_finite_nonnegative_and_sum_to_one(
            raw in prop::collection::vec(prop_oneof![-1.0f32..1e6, Just(0.0), Just(f32::NAN), Just(f32::INFINITY), Just(1e-30)], 1..9),
        ) {
            let mut w = raw.clone();
            let ok = normalise_weights(&mut w);
            prop_assert!(w.iter().all(|v| v.is_finite() && *v >= 0.0));
            let finite_positive: f32 = raw.iter().filter(|v| v.is_finite() && **v > 0.0).sum();
            if ok {
                prop_assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-4);
                // A camera that contributed nothing gets no weight.
                for (r, v) in raw.iter().zip(&w) {
                    prop_assert!(r.is_finite() && *r > 0.0 || *v == 0.0);
                }
            } else {
                prop_assert!(!(finite_positive > 0.0 && finite_positive.is_finite()));
                prop_assert!(w.iter().all(|v| *v == 0.0));
            }
        }

        #[test]
        fn angular_weights_are_in_unit_interval(
            eye in prop::array::uniform3(-5.0f32..5.0),
            k in 1usize..10,
            gamma in 0.01f32..3.0,
        ) {
            let cams = ring(8);
            let near = nearest_cameras(Vec3::from_array(eye), Vec3::ZERO, &cams, k, gamma);
            prop_assert_eq!(near.len(), k.min(8));
            prop_assert!(near.iter().all(|(_, w)| w.is_finite() && *w >= 0.0 && *w <= 1.0));
            prop_assert!(near.windows(2).all(|p| p[0].1 >= p[1].1));
        }
    }

    /// A cube seen by a ring of cameras: rendering a capture view from the
    /// layers reproduces that camera's (flat) colour, and a cube face that
    /// no camera sees stays transparent.
    #[test]
    fn renders_capture_colour_back() {
        let obj = parse_obj(
            "v -0.5 -0.5 0.5\nv 0.5 -0.5 0.5\nv 0.5 0.5 0.5\nv -0.5 0.5 0.5\n\
             vt 0.1 0.1\nvt 0.9 0.1\nvt 0.9 0.9\nvt 0.1 0.9\n\
             f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n",
        )
        .expect("valid");
        let cams = ring(8);
        let imgs: Vec<LinearImage> = cams
            .iter()
            .map(|c| {
                let mut img = LinearImage::new(c.width, c.height);
                img.data.fill(Vec4::new(0.2, 0.4, 0.6, 1.0));
                img
            })
            .collect();
        let atlas = UvAtlas::new(&obj.topology, 64, 4).expect("atlas");
        let stack = build_layers(
            &atlas,
            &obj.topology,
            &obj.positions,
            &cams,
            &imgs,
            &LayerParams::default(),
        )
        .expect("layers");
        for mode in [BlendMode::Blend, BlendMode::BestCamera] {
            let img = render(
                &cams[0],
                &obj.topology,
                &obj.positions,
                &stack,
                &cams,
                &RenderParams {
                    mode,
                    ..Default::default()
                },
            )
            .expect("render");
            let covered: Vec<&Vec4> = img.data.iter().filter(|v| v.w > 0.0).collect();
            assert!(covered.len() > 200, "{}", covered.len());
            for v in covered {
                assert!(
                    (v.truncate() - Vec3::new(0.2, 0.4, 0.6))
                        .abs()
                        .max_element()
                        < 0.01,
                    "{v}"
                );
            }
        }
        // Seen from behind, the quad's back faces away from every blended camera:
        // the renderer falls back to the top layer instead of dividing by zero.
        let back = render(
            &cams[4],
            &obj.topology,
            &obj.positions,
            &stack,
            &cams,
            &RenderParams::default(),
        )
        .expect("render");
        assert!(back.data.iter().all(|v| v.is_finite()));
    }

    /// The quad of [`renders_capture_colour_back`] seen by a ring whose
    /// cameras each photograph a different flat colour, with λ = all.
    fn coloured_ring() -> (Topology, Vec<Vec3>, Vec<Camera>, LayerStack, Vec<Vec3>) {
        let obj = parse_obj(
            "v -0.5 -0.5 0.5\nv 0.5 -0.5 0.5\nv 0.5 0.5 0.5\nv -0.5 0.5 0.5\n\
             vt 0.1 0.1\nvt 0.9 0.1\nvt 0.9 0.9\nvt 0.1 0.9\n\
             f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n",
        )
        .expect("valid");
        let cams = ring(8);
        let colours: Vec<Vec3> = (0..8)
            .map(|i| Vec3::new(0.1 + 0.1 * i as f32, 0.5, 0.9 - 0.1 * i as f32))
            .collect();
        let imgs: Vec<LinearImage> = cams
            .iter()
            .zip(&colours)
            .map(|(c, rgb)| {
                let mut img = LinearImage::new(c.width, c.height);
                img.data.fill(rgb.extend(1.0));
                img
            })
            .collect();
        let atlas = UvAtlas::new(&obj.topology, 64, 4).expect("atlas");
        let stack = build_layers(
            &atlas,
            &obj.topology,
            &obj.positions,
            &cams,
            &imgs,
            &LayerParams {
                layers: 8,
                ..LayerParams::default()
            },
        )
        .expect("layers");
        (obj.topology, obj.positions, cams, stack, colours)
    }

    /// At a capture camera, the rules that claim it reproduce that
    /// camera's own photograph; Eq. 1 mixes in its neighbours.
    #[test]
    fn capture_views_are_reproduced_by_ulr_and_natural() {
        let (topo, pos, cams, stack, colours) = coloured_ring();
        // Cameras 7, 0 and 1 face the quad (at z = +0.5, facing +Z).
        for c in [7usize, 0, 1] {
            for blend in BlendRule::ALL {
                let img = render(
                    &cams[c],
                    &topo,
                    &pos,
                    &stack,
                    &cams,
                    &RenderParams {
                        blend,
                        ..Default::default()
                    },
                )
                .expect("render");
                let covered: Vec<&Vec4> = img.data.iter().filter(|v| v.w > 0.0).collect();
                assert!(covered.len() > 100, "{}", covered.len());
                let worst = covered
                    .iter()
                    .map(|v| (v.truncate() - colours[c]).abs().max_element())
                    .fold(0.0f32, f32::max);
                // 8-bit sRGB storage of the layers: half a step at most.
                if blend.reproduces_capture_views() {
                    assert!(worst < 0.004, "{blend} at camera {c}: {worst}");
                } else {
                    assert!(
                        worst > 0.02,
                        "{blend} at camera {c} mixes neighbours: {worst}"
                    );
                }
            }
        }
    }

    /// Coverage-aware supersampling: interior pixels keep their one-sample
    /// colour, silhouette pixels get fractional alpha, and the image's total
    /// coverage is close to the one-sample render's.
    #[test]
    fn edge_aware_samples_only_touch_edges() {
        let (topo, pos, cams, stack, _) = coloured_ring();
        let cam = &cams[1];
        let one = ViewGeometry::new(cam, &topo, &pos).expect("geometry");
        let three = ViewGeometry::with_samples(cam, &topo, &pos, 3).expect("geometry");
        assert_eq!(three.samples, 3);
        let p = RenderParams::default();
        let a = render_view(&one, &stack, &cams, &p).expect("render");
        let b = render_view(&three, &stack, &cams, &p).expect("render");
        let mut edges = 0;
        for (x, y) in a.data.iter().zip(&b.data) {
            assert!(y.w >= 0.0 && y.w <= 1.0 + 1e-6, "{y}");
            if y.w > 0.0 && y.w < 1.0 - 1e-6 {
                edges += 1;
            } else if x.w == 1.0 && y.w > 1.0 - 1e-6 {
                // Interior: the centre sample, up to rasterising at 3×.
                assert!((x - y).abs().max_element() < 0.01, "{x} {y}");
            }
        }
        assert!(edges > 10, "{edges}");
        let (ca, cb): (f32, f32) = (
            a.data.iter().map(|v| v.w).sum(),
            b.data.iter().map(|v| v.w).sum(),
        );
        assert!((ca - cb).abs() < 0.1 * ca, "{ca} {cb}");
        for bad in [0, 2, 9] {
            assert_eq!(
                ViewGeometry::with_samples(cam, &topo, &pos, bad).err(),
                Some(RenderError::BadSamples(bad))
            );
        }
    }
}
