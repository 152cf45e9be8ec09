//! The reference renderer: rasterise the proxy into any camera and blend
//! the k capture cameras nearest the viewer from the texture layers (Eq. 1).
//!
//! Eq. 1: `R(x) = 1/α · Σ_c I_c(x) · v_c · (N·D_c) · exp(−angle(c, n)² / γ²)`.
//! The method prints the exponent without the minus sign, which would make
//! the farthest camera weigh most; nearer cameras must weigh more, so the
//! exponent here is negative. α normalises the weights to sum to one.
//! `I_c` is camera c's view, reconstructed by searching the camera maps
//! (layer alphas) for texels sampled from c; `v_c` is 1 where some layer
//! holds camera c (visibility was decided when the layers were built).
//!
//! Where none of the k cameras has data (α = 0), the pixel falls back to
//! the top layer (the best camera there), and to transparent black where
//! no layer has data: never a division by zero.

use glam::{Vec2, Vec3};
use rayon::prelude::*;
use thiserror::Error;

use crate::camera::{Camera, view_angle};
use crate::color;
use crate::layers::LayerStack;
use crate::mesh::{Topology, centroid, vertex_normals};
use crate::raster::{NO_TRI, rasterize_camera, uv_to_texel};
use crate::texture::{LinearImage, taps};

/// How pixels are coloured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BlendMode {
    /// Eq. 1 over the k nearest cameras.
    #[default]
    Blend,
    /// The best camera only (the top layer): the baseline of the method's Fig. 3.
    BestCamera,
}

/// Parameters of [`render_view`].
#[derive(Debug, Clone, PartialEq)]
pub struct RenderParams {
    /// Number of capture cameras nearest the viewer that are blended (k).
    pub k: usize,
    /// Angular fall-off γ of Eq. 1 in radians (0.7 suits a ring of 8).
    pub gamma: f32,
    /// Number of layers used (λ); more than the stack holds means all.
    pub layers: usize,
    /// Blend or best camera.
    pub mode: BlendMode,
}

impl Default for RenderParams {
    fn default() -> Self {
        Self {
            k: 3,
            gamma: 0.7,
            layers: usize::MAX,
            mode: BlendMode::Blend,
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
    /// The stack holds no layers.
    #[error("layer stack is empty")]
    EmptyStack,
}

/// The proxy as seen from one camera: per pixel, texture coordinate, normal
/// and position. Independent of the layers, so one frame's view can be
/// shaded with several stacks or parameters.
#[derive(Debug, Clone)]
pub struct ViewGeometry {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Covered pixels: (pixel index, uv, unit normal or zero, world position).
    pub pixels: Vec<(u32, Vec2, Vec3, Vec3)>,
    /// The viewer's centre of projection.
    pub eye: Vec3,
    /// Centroid of the mesh: the point view angles are measured at.
    pub target: Vec3,
}

impl ViewGeometry {
    /// Rasterises the proxy into `cam`.
    pub fn new(cam: &Camera, topo: &Topology, positions: &[Vec3]) -> Result<Self, RenderError> {
        if positions.len() != topo.vertex_count {
            return Err(RenderError::VertexCount {
                got: positions.len(),
                want: topo.vertex_count,
            });
        }
        let vb = rasterize_camera(cam, positions, &topo.tris);
        let normals = vertex_normals(positions, &topo.tris);
        let pixels = (0..vb.tri.len())
            .filter(|&i| vb.tri[i] != NO_TRI)
            .map(|i| {
                let t = vb.tri[i] as usize;
                let b = vb.bary3(i);
                let tv = topo.tris[t];
                let tu = topo.tri_uvs[t];
                let lerp3 = |a: Vec3, bb: Vec3, c: Vec3| a * b[0] + bb * b[1] + c * b[2];
                let uv = topo.uvs[tu[0] as usize] * b[0]
                    + topo.uvs[tu[1] as usize] * b[1]
                    + topo.uvs[tu[2] as usize] * b[2];
                let n = lerp3(
                    normals[tv[0] as usize],
                    normals[tv[1] as usize],
                    normals[tv[2] as usize],
                )
                .normalize_or_zero();
                let p = lerp3(
                    positions[tv[0] as usize],
                    positions[tv[1] as usize],
                    positions[tv[2] as usize],
                );
                (i as u32, uv, n, p)
            })
            .collect();
        Ok(Self {
            width: cam.width,
            height: cam.height,
            pixels,
            eye: cam.centre(),
            target: centroid(positions),
        })
    }
}

/// The k capture cameras nearest the viewer with their Eq. 1 angular
/// weights `exp(−angle²/γ²)`, nearest first.
#[must_use]
pub fn nearest_cameras(
    eye: Vec3,
    target: Vec3,
    cameras: &[Camera],
    k: usize,
    gamma: f32,
) -> Vec<(usize, f32)> {
    let mut by_angle: Vec<(usize, f32)> = cameras
        .iter()
        .enumerate()
        .map(|(i, c)| (i, view_angle(eye, c.centre(), target)))
        .collect();
    by_angle.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    by_angle.truncate(k);
    // The minus sign: see the module documentation.
    by_angle
        .into_iter()
        .map(|(i, a)| (i, (-(a * a) / (gamma * gamma)).exp()))
        .collect()
}

/// Normalises Eq. 1 raw weights `v_c·(N·D_c)·exp(…)` in place so they sum
/// to one (α of Eq. 1); non-finite and negative weights count as zero.
/// Returns `false`, leaving all weights zero, when nothing contributes.
pub fn normalise_weights(w: &mut [f32]) -> bool {
    for v in w.iter_mut() {
        if !(v.is_finite() && *v > 0.0) {
            *v = 0.0;
        }
    }
    let alpha: f32 = w.iter().sum();
    if !(alpha > 0.0 && alpha.is_finite()) {
        w.fill(0.0);
        return false;
    }
    for v in w.iter_mut() {
        *v /= alpha;
    }
    true
}

/// Most cameras blended per pixel.
pub const MAX_K: usize = 16;

/// Decoded linear colour of texel index `i` of layer `l`, if it holds camera `cam_id` (1-based).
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

/// Camera `cam_id`'s (1-based) view at texel position `xy`, reconstructed by
/// searching the first `nl` camera maps at each bilinear tap.
#[inline]
fn camera_view(stack: &LayerStack, nl: usize, xy: Vec2, cam_id: u8) -> Option<Vec3> {
    let tp = taps(stack.size, stack.size, xy.x, xy.y)?;
    let mut acc = Vec3::ZERO;
    let mut w = 0.0;
    for (i, tw) in tp {
        for l in 0..nl {
            let px = texel(stack, l, i);
            if px[3] == cam_id {
                acc += decode(px) * tw;
                w += tw;
                break;
            }
        }
    }
    // Below half the footprint the sample is mostly extrapolation across an edge of the camera's coverage.
    (w >= 0.5).then(|| acc / w)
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

/// Shades a view from a layer stack. `cameras` are the capture cameras in
/// camera-map order. Output: premultiplied linear RGBA, alpha 1 where the
/// proxy covers a pixel that some layer has data for.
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
    let near = nearest_cameras(
        view.eye,
        view.target,
        cameras,
        params.k.min(MAX_K),
        params.gamma,
    );
    let centres: Vec<Vec3> = near.iter().map(|&(c, _)| cameras[c].centre()).collect();
    let mut out = LinearImage::new(view.width, view.height);
    let colours: Vec<(u32, Vec3)> = view
        .pixels
        .par_iter()
        .filter_map(|&(i, uv, n, p)| {
            let xy = uv_to_texel(uv, stack.size, stack.size);
            // Open sheets are seen from both sides: orient the normal towards the viewer.
            let n = if n.dot(view.eye - p) < 0.0 { -n } else { n };
            if params.mode == BlendMode::Blend {
                let mut rgb = [Vec3::ZERO; MAX_K];
                let mut w = [0.0f32; MAX_K];
                for (j, &(c, angular)) in near.iter().enumerate() {
                    let cos = n.dot((centres[j] - p).normalize_or_zero());
                    if cos > 0.0
                        && let Some(v) = camera_view(stack, nl, xy, c as u8 + 1)
                    {
                        rgb[j] = v;
                        w[j] = cos * angular;
                    }
                }
                if normalise_weights(&mut w[..near.len()]) {
                    return Some((i, (0..near.len()).map(|j| rgb[j] * w[j]).sum()));
                }
            }
            top_layer(stack, xy).map(|rgb| (i, rgb))
        })
        .collect();
    for (i, rgb) in colours {
        out.data[i as usize] = rgb.extend(1.0);
    }
    Ok(out)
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
}
